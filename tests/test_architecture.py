"""The import rules of DESIGN.md: only tools/ wires firmware, hal and plant together."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "firmware": {"plant", "tools"},
    "hal": {"firmware", "plant", "tools"},
    "plant": {"firmware", "tools"},
}
WALL_CLOCK = ("time.time(", "time.perf_counter", "time.monotonic", "datetime.now")


def _imports(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_only_what_it_may(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package}/ has no modules"
    bad = {
        str(f.relative_to(ROOT)): sorted(_imports(f) & FORBIDDEN[package])
        for f in files
        if _imports(f) & FORBIDDEN[package]
    }
    assert not bad, f"import rule broken: {bad}"


def test_firmware_reads_no_wall_clock_outside_clock_module():
    offenders = []
    for f in sorted((ROOT / "firmware").rglob("*.py")):
        if "clock" in f.name:
            continue
        text = f.read_text()
        offenders += [f"{f.name}: {w}" for w in WALL_CLOCK if w in text]
    assert not offenders, offenders


# -- tools/: no private reach, small modules and functions, one name per module ----------------
TOOLS = ROOT / "tools"
MODULE_LINES = 350
FUNCTION_LINES = 60
VERB_LINES = 120  # a CLI verb parses and prints (~100 lines)
STDLIB_PRIVATE_TYPES = {"argparse._SubParsersAction"}  # argparse's subparsers have no public type


def _tools_files() -> list[pathlib.Path]:
    return sorted(TOOLS.rglob("*.py"))


def _rel(f: pathlib.Path) -> str:
    return str(f.relative_to(ROOT))


def test_tools_reaches_into_no_private_attribute():
    """`obj._name` is only ever `self._name` / `cls._name`: no reaching into another object's
    (or another package's) privates, by attribute or by `getattr(obj, "_name")`."""
    bad = []
    for f in _tools_files():
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id in ("getattr", "hasattr", "setattr") and len(node.args) > 1
                    and not (isinstance(node.args[0], ast.Name)
                             and node.args[0].id in ("self", "cls"))
                    and isinstance(node.args[1], ast.Constant)
                    and str(node.args[1].value).startswith("_")):
                bad.append(f"{_rel(f)}:{node.lineno}: {ast.unparse(node)}")
            if not (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                continue
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            text = ast.unparse(node)
            if text not in STDLIB_PRIVATE_TYPES:
                bad.append(f"{_rel(f)}:{node.lineno}: {text}")
    assert not bad, bad


def test_tools_modules_and_functions_are_small():
    bad = []
    for f in _tools_files():
        rel = _rel(f)
        n = len(f.read_text().splitlines())
        limit = VERB_LINES if f.parent.name == "commands" else MODULE_LINES
        if n > limit:
            bad.append(f"{rel}: {n} lines (at most {limit})")
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > FUNCTION_LINES:
                    bad.append(f"{rel}:{node.name}: {length} lines (at most {FUNCTION_LINES})")
    assert not bad, bad


def test_no_two_modules_share_a_name():
    """Module names say what they are: within tools/ (verbs and bench cases are named by their
    command) and against firmware/, hal/, plant/ (each package's `errors.py` excepted)."""
    def names(root: pathlib.Path, skip: tuple[str, ...] = ()) -> list[pathlib.Path]:
        return [f for f in root.rglob("*.py")
                if f.name != "__init__.py" and not any(s in f.parts for s in skip)]

    tools = names(TOOLS, skip=("commands", "benchmarks"))
    others = [f for p in ("firmware", "hal", "plant") for f in names(ROOT / p)]
    seen: dict[str, list[str]] = {}
    for f in [*tools, *others]:
        seen.setdefault(f.name, []).append(_rel(f))
    clash = {n: where for n, where in seen.items()
             if len(where) > 1 and n != "errors.py"
             and any(w.startswith("tools/") for w in where)}
    assert not clash, clash


# -- every key of every TOML file is read by the code ------------------------------------------
def _leaf_keys(doc: dict, prefix: str = "") -> set[str]:
    out: set[str] = set()
    for k, v in doc.items():
        key = f"{prefix}.{k}" if prefix else k
        out |= _leaf_keys(v, key) if isinstance(v, dict) else {key}
    return out


def _toml_loaders():
    """(file, table inside it or None, loader) for every TOML file of the repository."""
    from firmware.params import DEFAULT_PATH as FW
    from firmware.params import load_params
    from hal.hal_config import DEFAULT_HAL_TOML, load_hal_config
    from plant.params import DEFAULT_PATH as ROBOT
    from plant.params import load_robot
    from tools.analysis.margin_report import CONFIG_PATH as MARGIN
    from tools.analysis.margin_report import load_config as load_margin
    from tools.assembly import plan_run
    from tools.foxglove.view_config import CONFIG_PATH as VIEW_TOML
    from tools.foxglove.view_config import load_view_config
    from tools.profiles import PROFILES_PATH, load_profile, profile_names
    from tools.reproduce import REPRODUCE_TOML, jobs, rows
    from tools.scenarios import SCENARIOS
    from tools.scenarios.base import SCENARIOS_TOML
    from tools.sweep.settings import SWEEP_TOML, settings
    from tools.sweep.sweep_spec import load_spec

    out = [(DEFAULT_HAL_TOML, None, load_hal_config), (ROBOT, None, load_robot),
           (FW, None, load_params), (REPRODUCE_TOML, None, lambda: (jobs(False), rows())),
           (MARGIN, None, load_margin)]
    out += [(PROFILES_PATH, n, lambda n=n: load_profile(n)) for n in profile_names()]
    out += [(SCENARIOS_TOML, n, lambda n=n: plan_run(n)) for n in SCENARIOS]
    out.append((SWEEP_TOML, None, settings.__wrapped__))  # past the per-process cache
    out += [(p, None, lambda p=p: load_spec(p)) for p in sorted((ROOT / "sweeps").glob("*.toml"))]
    out.append((VIEW_TOML, None, load_view_config))
    return out


def test_every_toml_file_has_a_loader_here():
    files = {p for p in ROOT.rglob("*.toml") if p.name != "pyproject.toml"
             and ".venv" not in p.parts}
    assert files == {f for f, _, _ in _toml_loaders()}


@pytest.mark.parametrize("path, table, load", _toml_loaders(),
                         ids=lambda v: v.name if isinstance(v, pathlib.Path) else None)
def test_every_toml_key_is_read_by_its_loader(path, table, load, monkeypatch):
    from hal import config
    from hal.config import load_toml

    read: set[str] = set()
    original = config.Table._get

    def spy(self, name, default):
        read.add(self.key(name))
        return original(self, name, default)

    monkeypatch.setattr(config.Table, "_get", spy)
    load()
    doc = load_toml(path)
    doc = doc[table] if table is not None else doc
    keys = set()
    for k, v in doc.items():  # arrays of tables ([[row]]) are read entry by entry as KIND[i]
        if isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
            keys |= {f"{k}[{i}].{leaf}" for i, e in enumerate(v) for leaf in _leaf_keys(e)}
        else:
            keys |= _leaf_keys({k: v})
    if table is not None:  # a table's loader may or may not name it in its keys
        read |= {k.removeprefix(f"{table}.") for k in read}
    unread = sorted(keys - read)
    assert not unread, f"{path.name}{f' [{table}]' if table else ''}: never read: {unread}"
