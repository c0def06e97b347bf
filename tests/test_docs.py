"""The documentation site and its API reference, built from the docstrings.

`mkdocs build --strict` turns every warning into an error: a broken link between pages, a
docstring section griffe cannot parse, an `Args:` entry that names no parameter. The API pages
render each subpackage from its `__all__`, so every exported name must appear in them; and a
docstring with a wrong parameter name must break the build, or the check would prove nothing.
"""

import importlib
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = (
    "jaxnav",
    "jaxnav.sim",
    "jaxnav.runs",
    "jaxnav.learn",
    "jaxnav.env",
    "jaxnav.viz",
    "jaxnav.paper",
    "jaxnav.bench",
    "jaxnav.cli",
)


def _page(package: str) -> str:
    """The API page of `package` under `docs/api/` (`jaxnav` -> `jaxnav`, `jaxnav.sim` -> `sim`)."""
    return package.rpartition(".")[2]


def _build(config: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config), "--site-dir", str(site)],
        capture_output=True,
        text=True,
        cwd=config.parent,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    run = _build(ROOT / "mkdocs.yml", out)
    assert run.returncode == 0, f"mkdocs build --strict failed:\n{run.stdout}\n{run.stderr}"
    return out


def test_api_pages_render_the_facades():
    # Each page is one `:::` directive on its package: members come from `__all__` at build time.
    for package in PACKAGES:
        text = (ROOT / "docs" / "api" / f"{_page(package)}.md").read_text()
        assert re.search(rf"^::: {re.escape(package)}$", text, re.M), f"docs/api/{_page(package)}.md"
    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]
    api = next(entry["API reference"] for entry in nav if "API reference" in entry)
    assert [next(iter(e)) for e in api] == list(PACKAGES)


def test_every_exported_name_is_in_the_api_reference(site):
    anchors = set()
    for package in PACKAGES:
        page = site / "api" / _page(package) / "index.html"
        anchors |= set(re.findall(r'id="(jaxnav[\w.]*)"', page.read_text()))
    missing = [
        f"{package}.{name}"
        for package in PACKAGES
        for name in importlib.import_module(package).__all__
        if f"{package}.{name}" not in anchors
    ]
    assert not missing, f"exported but not in the built API pages: {missing}"


def test_pages_are_built(site):
    for page in ("index.html", "design/index.html", "results/index.html", "deviations/index.html"):
        assert (site / page).is_file(), page
    assert "jaxnav.sim.rollout" in (site / "api" / "sim" / "index.html").read_text()


def test_a_wrong_parameter_name_breaks_the_strict_build(tmp_path):
    # The repository's handler options on a one-function package whose docstring names a
    # parameter the function does not have.
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "index.md").write_text("::: badpkg\n")
    (tmp_path / "badpkg.py").write_text(
        textwrap.dedent(
            '''
            """A package with one bad docstring."""


            def f(x):
                """Doubles `x`.

                Args:
                    y: not a parameter of `f`.

                Returns:
                    `2 x`.
                """
                return 2 * x
            '''
        )
    )
    plugins = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["plugins"]
    for plugin in plugins:
        if isinstance(plugin, dict) and "mkdocstrings" in plugin:
            plugin["mkdocstrings"]["handlers"]["python"]["paths"] = ["."]
    config = tmp_path / "mkdocs.yml"
    config.write_text(yaml.safe_dump({"site_name": "bad", "nav": ["index.md"], "plugins": plugins}))
    run = _build(config, tmp_path / "site")
    assert run.returncode != 0
    assert "does not appear in the function signature" in run.stdout + run.stderr


def _resolves(name: str) -> bool:
    """Whether the dotted `jaxnav...` path names a module or an attribute reachable from one."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for part in parts[i:]:
                obj = getattr(obj, part)
        except AttributeError:
            return False
        return True
    return False


def test_every_dotted_path_in_docs_and_docstrings_resolves():
    """Every dotted jaxnav path named in backticks in the repository (but the history) exists."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    bad = set()
    for f in files:
        if not f.endswith((".py", ".md", ".ipynb")) or f == "CHANGELOG.md" or not (ROOT / f).exists():
            continue
        for m in re.finditer(r"`(jaxnav(?:\.\w+)+)(?:\(\))?`", (ROOT / f).read_text()):
            if not _resolves(m.group(1)):
                bad.add(f"{f}: {m.group(1)}")
    assert not bad, "dotted paths that do not resolve:\n" + "\n".join(sorted(bad))
    assert not _resolves("jaxnav.sim.no_such_name") and _resolves("jaxnav.sim.rollout")
