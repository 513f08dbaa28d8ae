"""The floors: analysis is the ground floor; no module reaches into another's private names."""

import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
PACKAGES = ("agents", "market", "analysis", "scenarios")


def test_analysis_loads_without_mesa_market_or_agents():
    code = (
        "import importlib, pkgutil, sys, analysis\n"
        "for m in pkgutil.walk_packages(analysis.__path__, 'analysis.'):\n"
        "    importlib.import_module(m.name)\n"
        "print(' '.join(sorted(k for k in ('mesa', 'market', 'agents', 'scenarios', 'networkx')"
        " if k in sys.modules)))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, check=True)
    assert done.stdout.strip() == ""


def _imports(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            yield node.module or "", node.level, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, 0, []


def _sources():
    for pkg in PACKAGES:
        folder = ROOT / pkg
        if folder.is_dir():
            yield from sorted(folder.rglob("*.py"))


def test_no_module_imports_an_underscored_name_from_another():
    crossings = []
    for path in _sources():
        for module, _, names in _imports(path):
            parts = [p for p in module.split(".") if p]
            private = [p for p in parts if p.startswith("_") and not p.startswith("__")]
            private += [n for n in names if n.startswith("_") and not n.startswith("__")]
            if private:
                crossings.append(f"{path.relative_to(ROOT)}: {module} {names}")
    assert crossings == []


def test_imports_point_down_the_floors():
    below = {"agents": set(), "analysis": set(), "market": {"agents", "analysis"},
             "scenarios": {"market", "agents", "analysis"}}
    wrong = []
    for path in _sources():
        floor = path.relative_to(ROOT).parts[0]
        for module, level, _ in _imports(path):
            if level:
                continue  # relative: inside the same package
            top = module.split(".")[0]
            if top in below and top != floor and top not in below[floor]:
                wrong.append(f"{path.relative_to(ROOT)} imports {module}")
    assert wrong == []
