"""The version in one place, the LICENSE and the CHANGELOG (the wheel itself: .ci/smoke.sh)."""

import importlib.metadata
import re
import tomllib
from pathlib import Path

import pytest

import jaxshade as js
from jaxshade._cli import main


ROOT = Path(__file__).resolve().parents[1]


def test_version_lives_in_one_place():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"]
    assert project["project"]["dynamic"] == ["version"]
    assert project["tool"]["hatch"]["version"]["path"] == "jaxshade/__init__.py"
    source = (ROOT / "jaxshade" / "__init__.py").read_text()
    assert re.findall(r'^__version__ = "([^"]+)"', source, re.M) == [js.__version__]
    assert re.fullmatch(r"\d+\.\d+\.\d+([.-]?\w+)*", js.__version__)


def test_installed_metadata_matches():
    try:
        installed = importlib.metadata.version("jaxshade")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("jaxshade is not installed (run from a bare checkout)")
    assert installed == js.__version__


def test_cli_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"jaxshade {js.__version__}"


def test_license_and_changelog():
    license_text = (ROOT / "LICENSE").read_text()
    assert license_text.startswith("MIT License")
    assert "Copyright (c) 2026 the jaxshade authors" in license_text
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["project"]["license"] == {"text": "MIT"}
    changelog = (ROOT / "CHANGELOG.md").read_text()
    sections = re.findall(r"^## (.+)$", changelog, re.M)
    assert sections[0] == "Unreleased"  # Keep a Changelog: always on top, maybe empty
    assert any(s.startswith(js.__version__ + " - ") for s in sections[1:]), sections
    assert "`js.load_mesh(path)`" in changelog
