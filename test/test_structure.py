"""The code's structure, read from the sources (``ast``): layers that only look down, no import circle,
function-local imports only where a dependency is meant to load lazily, no reaching into private names.

:data:`LAYERS` is the module map, bottom first: a module may import only modules listed before it (so
there can be no circle). A new module gets its place here; ``docs/design.md`` (Code layout) says why
each layer is where it is.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

LAYERS: dict[str, list[str]] = {
    # the simulator, with the shared contract at its bottom
    "panda_bench_sim": [
        "contract", "contract.panda", "contract.config", "contract.events", "contract.topics", "contract.compiled",
        "contract.cdr", "contract.qos", "contract.trajectory", "contract.messages", "contract.bag_format",
        "contract.physics", "contract.fork_server", "", "kinematics", "dynamics", "limits", "physics_mujoco",
        "scenario", "core", "pacing", "backlog", "ros_io", "tf", "node",
    ],
    # controller cores, their registry and gain files, controller_node
    "panda_bench_controllers": [
        "", "pid", "base", "pid_controllers", "effort", "computed_torque", "impedance", "aic", "mrac", "registry",
        "gains", "node",
    ],
    # reading bags, metrics, statistics, the report
    "panda_bench_analysis": [
        "", "choices", "workers", "stats", "metrics", "admissibility", "bag", "analysis", "table_format", "study_stats",
        "tables", "figures", "tuning_report", "leaderboard_stats", "leaderboard_report", "report", "export", "replay",
    ],
    # orchestration: the run model at the bottom, the engines on it, then studies and tuning, the CLI on top
    "panda_bench_tasks": [
        "", "choices", "task", "bag", "held_run", "run_model", "twins", "live", "task_node", "recorder", "container",
        "engine", "graph", "runner", "executors", "study", "tuning", "leaderboard", "cli",
    ],
}
RANK = {(pkg + ("." + mod if mod else "")): (p, m)
        for p, (pkg, mods) in enumerate(LAYERS.items()) for m, mod in enumerate(mods)}


def module_files() -> dict[str, Path]:
    out = {}
    for pkg in LAYERS:
        for path in sorted((REPO / pkg).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = module_files()


def imports_of(module: str, path: Path):
    """(line, imported project module, function-local?, line text) of every import in ``path``."""
    tree = ast.parse(path.read_text())
    lines = path.read_text().splitlines()
    local_nodes = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                   for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}
    is_package = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base if is_package else base[:-1]
                base = base[:len(base) - (node.level - 1)]
                origin = ".".join(base + ([node.module] if node.module else []))
            else:
                origin = node.module
            # `from package import submodule` imports the submodule
            targets = [f"{origin}.{a.name}" if f"{origin}.{a.name}" in MODULES else origin for a in node.names]
        else:
            continue
        for target in dict.fromkeys(targets):
            yield node.lineno, target, id(node) in local_nodes, lines[node.end_lineno - 1]


def test_every_module_has_its_place_in_the_layers():
    unplaced = sorted(set(MODULES) - set(RANK))
    gone = sorted(set(RANK) - set(MODULES))
    assert not unplaced, f"modules without a place in LAYERS: {unplaced}"
    assert not gone, f"LAYERS names modules that do not exist: {gone}"


def test_imports_only_look_down():
    """No module imports a module at or above its own place: no upward import, no circle."""
    bad = []
    for module, path in MODULES.items():
        for line, target, _, _ in imports_of(module, path):
            if target.split(".")[0] not in LAYERS:
                continue
            if target not in RANK:
                bad.append(f"{path.relative_to(REPO)}:{line}: imports {target}, which has no place in LAYERS")
            elif RANK[target] >= RANK[module]:
                bad.append(f"{path.relative_to(REPO)}:{line}: {module} imports {target}, which is not below it")
    assert not bad, "\n".join(bad)


def test_local_imports_say_why_they_are_lazy():
    """A function-local import is only for a dependency meant to load lazily, and says so (``# lazy: why``)."""
    bad = [f"{path.relative_to(REPO)}:{line}: {text.strip()}"
           for module, path in MODULES.items()
           for line, target, local, text in imports_of(module, path)
           if local and "# lazy:" not in text]
    assert not bad, "function-local imports without a '# lazy: <why>' comment:\n" + "\n".join(bad)


# Public, documented names that start with an underscore: os._exit ends a forked child without the parent's
# clean-up (the fork server's workers).
PUBLIC_UNDERSCORED = {"os._exit"}


def test_no_module_reaches_into_private_names():
    """No ``from m import _x`` and no ``obj._x`` except on ``self``, ``cls`` or ``super()``."""
    bad = []
    for path in MODULES.values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                bad += [f"{path.relative_to(REPO)}:{node.lineno}: from {node.module} import {a.name}"
                        for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
            elif isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                owner = node.value
                if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                    continue
                if isinstance(owner, ast.Call) and isinstance(owner.func, ast.Name) and owner.func.id == "super":
                    continue
                if ast.unparse(node) in PUBLIC_UNDERSCORED:
                    continue
                bad.append(f"{path.relative_to(REPO)}:{node.lineno}: {ast.unparse(node)}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("layer_bug", ["upward", "circle"])
def test_the_layer_check_finds_an_upward_import_and_a_circle(tmp_path, layer_bug, monkeypatch):
    """The check itself: an analysis module importing the CLI, or the run model importing a runner."""
    module, target = (("panda_bench_analysis.stats", "panda_bench_tasks.cli") if layer_bug == "upward"
                      else ("panda_bench_tasks.run_model", "panda_bench_tasks.runner"))
    fake = tmp_path / "fake.py"
    fake.write_text(f"import {target}\n")
    found = [(t, RANK[t] >= RANK[module]) for _, t, _, _ in imports_of(module, fake)]
    assert found == [(target, True)]


HEAVY = ("rclpy", "pybullet", "numba", "scipy", "matplotlib")


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["run", "--task", "pick_and_place"],
                                  ["study", "--engine", "nope", "x"]])
def test_help_and_argument_errors_load_no_ros_pybullet_or_numba(argv):
    """`panda-bench --help` and an argument error answer before any heavy import (issue 23, start-up)."""
    import subprocess
    import sys

    code = ("import sys\nfrom panda_bench_tasks.cli import main\ntry:\n    main(%r)\nexcept SystemExit as e:\n"
            "    code = e.code\nloaded = [m for m in %r if m in sys.modules]\nprint('LOADED', loaded, 'EXIT', code)\n"
            % (argv, HEAVY))
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    last = done.stdout.strip().splitlines()[-1]
    expected = 0 if argv[-1] == "--help" else 2
    assert last == f"LOADED [] EXIT {expected}", (last, done.stderr[-500:])
