"""pyproject.toml lists the packages by hand (assets/, exporters/ and retarget/ map into
physcap): every Python package of the tree must be in that list, or a wheel would install
without it."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_of_the_tree_is_in_the_wheel() -> None:
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {
        name: ROOT / setuptools.get("package-dir", {}).get(name, name.replace(".", "/"))
        for name in setuptools["packages"]
    }
    assert all((folder / "__init__.py").is_file() for folder in folders.values()), folders
    listed = {folder.resolve() for folder in folders.values()}
    in_tree = {
        init.parent.resolve()
        for top in ("physcap", "exporters", "retarget")
        for init in (ROOT / top).rglob("__init__.py")
    }
    assert in_tree <= listed, sorted(map(str, in_tree - listed))
    # No top-level name but physcap: "exporters" and "retarget" are other projects' names.
    assert all(name == "physcap" or name.startswith("physcap.") for name in setuptools["packages"])
    data = setuptools["package-data"]["physcap.assets"]
    assert all((folders["physcap.assets"] / pattern).is_file() for pattern in data)
