# The two set-up commands of the README: `make demo` and `make test`.
# Both create or refresh .venv from the pinned requirements.txt when needed.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test venv clean nftables bytecode

venv: $(STAMP)

$(STAMP): requirements.txt ppc_formation_ros/setup.py ppc_formation_msgs_py/setup.py
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	@# Put both ament_python packages on the venv's path (what an editable install does,
	@# without a build step); colcon users build them as usual instead.
	$(PY) -c "import sysconfig, pathlib; pathlib.Path(sysconfig.get_paths()['purelib'], 'ppc_formation.pth').write_text('$(CURDIR)/ppc_formation_msgs_py\n$(CURDIR)/ppc_formation_ros\n')"
	@touch $@

# The emulated-hosts tests drop packets with nftables' `nft` (docs/multi_host.md): installed from
# Debian's packages where we are root and it is missing; elsewhere those tests skip with the reason.
nftables:
	@if [ "$$(id -u)" = 0 ] && ! command -v nft >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing nftables (for --hosts --loss-pct)"; \
	  apt-get install -y -qq nftables >/dev/null 2>&1 || \
	  { apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq nftables >/dev/null 2>&1; } || \
	  echo "could not install nftables: the packet-loss tests will skip"; \
	fi

# Our packages are on the path by a .pth file, so pip never compiled them; where the
# environment sets PYTHONDONTWRITEBYTECODE, every node process would compile them again at
# start-up. compileall writes the __pycache__ that an install would have; it skips what is up
# to date.
bytecode: $(STAMP)
	@$(PY) -m compileall -q ppc_formation_ros/ppc_formation_ros ppc_formation_msgs_py/ppc_formation_msgs_py

demo: $(STAMP) bytecode
	$(PY) scripts/demo.py

# The tests in two parts: those that start no ROS process on both cores (pytest-xdist, a file
# to a worker), then the ROS tests one at a time, alone on the machine, since many of them time
# a real-time loop. `make test` fails if either part does; a Ctrl-C (pytest's exit 2) stops it.
test: $(STAMP) nftables bytecode
	@$(PY) -m pytest -m "not ros" -n 2 --dist loadfile; computed=$$?; \
	test $$computed -ne 2 || exit 2; \
	$(PY) -m pytest -m ros; ros=$$?; \
	test $$computed -eq 0 -a $$ros -eq 0

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
