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


def test_a_built_wheel_holds_every_subpackage_and_the_ride_data(tmp_path):
    # build exactly what `pip install .` would install (no isolation: the test extra
    # brings setuptools), then look inside
    import subprocess
    import zipfile

    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(tmp_path), str(ROOT)],
        check=True, capture_output=True, timeout=120,
    )
    (wheel,) = tmp_path.glob("pedalcal-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for pkg in subpackages_on_disk():
        assert pkg.replace(".", "/") + "/__init__.py" in names, f"{pkg} missing from the wheel"
    rides = {n for n in names if n.startswith("pedalcal/replay/data/rides/")}
    assert {Path(n).name for n in rides} >= {p.name for p in
                                            (ROOT / "replay/data/rides").glob("*.csv")}
