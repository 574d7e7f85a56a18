"""The four code folders install as one namespace, every subpackage listed."""

import importlib.util
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ("protocol", "estimator", "gateway", "replay")


def pyproject():
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def subpackages_on_disk():
    found = set()
    for top in FOLDERS:
        for init in (ROOT / top).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT)
            if "__pycache__" not in rel.parts:
                found.add("pedalcal." + ".".join(rel.parts))
    return found


def test_every_subpackage_is_listed_in_packages():
    listed = set(pyproject()["packages"])
    missing = subpackages_on_disk() - listed
    assert not missing, f"add to [tool.setuptools] packages in pyproject.toml: {sorted(missing)}"


def test_every_listed_package_is_mapped_to_its_folder():
    cfg = pyproject()
    for pkg in cfg["packages"]:
        folder = cfg["package-dir"].get(pkg)
        assert folder is not None, f"{pkg} has no package-dir entry"
        assert (ROOT / folder / "__init__.py").is_file(), f"{pkg} -> {folder} is not a package"
        assert folder == "/".join(pkg.split(".")[1:]), f"{pkg} maps to an unexpected {folder}"


def test_subpackages_import_under_the_namespace():
    for pkg in sorted(subpackages_on_disk()):
        module = importlib.import_module(pkg)
        assert Path(module.__file__).resolve().is_relative_to(ROOT)


def test_bare_folder_names_do_not_import():
    # the folders must only be reachable as pedalcal.*: a bare import would load
    # every module a second time under another name
    for top in FOLDERS:
        assert importlib.util.find_spec(top) is None, f"'import {top}' would succeed"
        assert top not in sys.modules


def test_console_script_points_at_the_cli():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    target = project["scripts"]["pedalcal"]
    module, func = target.split(":")
    assert callable(getattr(importlib.import_module(module), func))
