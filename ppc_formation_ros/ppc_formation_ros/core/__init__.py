"""The pure core: NumPy/SciPy only. Nothing under core/ may import rclpy or message types
(tests/test_layout.py checks this)."""
