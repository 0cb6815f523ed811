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
