"""The house rules a reader relies on: the core is pure, imports run one way, and no module
imports itself back through another."""
import ast

from conftest import ROOT

PKG = ROOT / "ppc_formation_ros" / "ppc_formation_ros"
NAME = "ppc_formation_ros"
ROS_MODULES = ("rclpy", "geometry_msgs", "sensor_msgs", "rosgraph_msgs", "std_msgs", "diagnostic_msgs",
               "builtin_interfaces", "ppc_formation_msgs_py", "mcap", "matplotlib", "mujoco")
#: the subpackages each subpackage may import (besides itself), bottom layer first
ALLOWED = {
    "core": set(),
    "runtime": set(),
    "analysis": {"core"},
    "bag": {"core"},
    "plants": {"core"},
    "nodes": {"core", "runtime", "bag", "plants", "cli.common"},
    "launcher": {"core", "runtime", "analysis", "bag"},
    "study": {"core", "analysis", "launcher"},
    "cli": {"core", "runtime", "analysis", "bag", "plants", "launcher", "study"},
    "tools": {"core", "runtime", "nodes", "launcher", "cli"},
}
#: the subpackages that must never import rclpy (the launcher sets a process's environment
#: before ROS starts, the core and the study run without ROS)
NO_RCLPY = ("core", "runtime", "analysis", "launcher", "study", "plants")


def module_name(path):
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imports_of(path):
    """Every module a file imports, anywhere in it (lazy imports too), as absolute names."""
    tree = ast.parse(path.read_text())
    here = module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            subs = [f"{mod}.{a.name}" for a in node.names]
            # `from . import x`: x is a module of ours, or a name the module `mod` defines
            yield from [s for s in subs if s in MODULES] or [mod]


def modules():
    return {module_name(p): p for p in PKG.rglob("*.py")}


MODULES = set(modules())


def internal(name, known):
    """The module of ours a name refers to (the longest known prefix), or None."""
    while name:
        if name in known:
            return name
        name = name.rpartition(".")[0]
    return None


def subpackage(mod):
    parts = mod.split(".")
    return parts[1] if len(parts) >= 2 else None


def test_core_never_imports_ros_messages_or_plotting():
    files = list((PKG / "core").glob("*.py"))
    assert len(files) >= 8
    for f in files:
        for name in imports_of(f):
            assert not name.startswith(ROS_MODULES), f"{f.name} imports {name}"
            assert not name.startswith(NAME + ".") or name.startswith(NAME + ".core"), \
                f"{f.name} imports {name}, outside core/"


def test_no_rclpy_below_the_nodes():
    for mod, path in modules().items():
        if subpackage(mod) in NO_RCLPY:
            for name in imports_of(path):
                assert not name.startswith("rclpy"), f"{mod} imports {name}"


def test_imports_run_down_the_layers():
    known = modules()
    top = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert top <= set(ALLOWED), f"a subpackage with no layer: {sorted(top - set(ALLOWED))}"
    loose = sorted(p.name for p in PKG.glob("*.py") if p.name != "__init__.py")
    assert not loose, f"modules loose at the package top: {loose}"
    for mod, path in known.items():
        layer = subpackage(mod)
        if layer is None:
            continue
        for name in imports_of(path):
            target = internal(name, known)
            if target is None or target == NAME:
                continue
            other = subpackage(target)
            ok = other == layer or other in ALLOWED[layer] or ".".join(target.split(".")[1:3]) in ALLOWED[layer]
            assert ok, f"{mod} imports {target}: {layer}/ may import only {sorted(ALLOWED[layer])}"


def test_no_import_cycles():
    known = modules()
    graph = {m: {t for n in imports_of(p) if (t := internal(n, known)) and t != m and t != NAME}
             for m, p in known.items()}
    # a package's __init__ importing its own modules is how Python packages work, not a cycle
    graph = {m: {t for t in ts if not (m.startswith(t + ".") and known[t].name == "__init__.py")}
             for m, ts in graph.items()}
    state = {}

    def visit(m, stack):
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycle = stack[stack.index(t):] + [t]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if t not in state:
                visit(t, stack + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
