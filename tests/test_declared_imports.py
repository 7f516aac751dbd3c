"""Every third-party import in the tree names a distribution that pyproject.toml declares.

A module installed by hand on one machine (scipy, once) hides a missing declaration: the suite
passes there and fails on a new user's machine at collection. This test reads the imports
statically (ast, every file, imports inside functions included: optional code paths count),
maps each top-level module to its distribution (the installed metadata where there is one,
else the module's own name) and fails naming the file, the module and the distribution.
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("tests", "bootstap", "model", "augment", "bench", "scripts")

# module -> distribution where the names differ (used when the module is not installed here)
KNOWN = {
    "cv2": "opencv-python-headless", "PIL": "pillow", "yaml": "pyyaml", "google": "protobuf",
    "mcap_ros1": "mcap-ros1-support", "mcap_ros2": "mcap-ros2-support", "mcap_protobuf": "mcap-protobuf-support",
    "foxglove_schemas_protobuf": "foxglove-schemas-protobuf", "hydra": "hydra-core", "flask": "flask",
}
# imported, but not ours to declare: each says why
EXEMPT = {
    "triton": "ships with torch's CUDA build; model/ops/compiling.py checks for it and says so in one line",
    "tapnet": "the official implementation, imported only from a local checkout (TAPNET_REF, bench --reference)",
}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def declared() -> set[str]:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(meta.get("dependencies", []))
    for extra in meta.get("optional-dependencies", {}).values():
        reqs += extra
    return {_norm(re.match(r"[A-Za-z0-9._-]+", r.strip()).group(0)) for r in reqs}


def local_names(path: Path) -> set[str]:
    """Modules of the tree itself: its own folder, the repository root, and the helper modules of the scanned
    folders (tests and scripts put each other's folders on sys.path)."""
    names = {p.name for p in ROOT.iterdir() if p.is_dir()}
    for folder in (path.parent, ROOT, *(ROOT / d for d in SCANNED)):
        names |= {p.stem for p in folder.glob("*.py")}
    return names


def third_party_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            mods.add(node.module.split(".")[0])
    return {m for m in mods if m not in sys.stdlib_module_names} - local_names(path)


def distributions(module: str, installed: dict[str, list[str]]) -> set[str]:
    found = {_norm(d) for d in installed.get(module, [])}
    return found or {_norm(KNOWN.get(module, module))}


def undeclared(files, have: set[str]) -> list[str]:
    installed = importlib.metadata.packages_distributions()
    bad = []
    for f in files:
        for m in sorted(third_party_imports(f)):
            if m in EXEMPT:
                continue
            dists = distributions(m, installed)
            if not dists & have:
                bad.append(f"{f.relative_to(ROOT)}: imports {m} (distribution {' or '.join(sorted(dists))}), "
                           "which no dependency list of pyproject.toml declares")
    return bad


def scanned_files():
    return sorted(p for d in SCANNED for p in (ROOT / d).rglob("*.py"))


def test_every_import_names_a_declared_distribution():
    bad = undeclared(scanned_files(), declared())
    assert not bad, "\n".join(bad)


def test_the_check_names_a_missing_declaration(tmp_path):
    """The check itself can fail: a declared set without scipy names tests/test_drift.py's import."""
    have = declared() - {"scipy"}
    bad = undeclared([ROOT / "tests" / "test_drift.py"], have)
    assert any("tests/test_drift.py: imports scipy (distribution scipy)" in b for b in bad), bad
    mod = tmp_path / "uses_numpy_in_a_function.py"
    mod.write_text("def f():\n    import numpy\n    from . import sibling\n    import json\n")
    assert third_party_imports(mod) == {"numpy"}  # optional paths count; stdlib and relative ones do not
