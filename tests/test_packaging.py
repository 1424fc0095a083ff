"""mavsearch installs like any other package: a wheel in a fresh venv, no checkout.

The wheel is built from a copy of the source tree, installed into a new venv
without system site packages (dependencies from pip's cache), and its
commands are run from an empty directory: the bundled scenarios must come
from the installed package, not from the checkout.  Building and installing
takes about a minute, so it is done once (one module fixture, one xdist group).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
from setuptools import find_packages

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("mavsearch", "sim_autopilot", "missions", "mavsearch_launcher.py", "pyproject.toml",
           "README.md", "LICENSE")

pytestmark = pytest.mark.xdist_group("wheel-venv")


STATIC = REPO / "mavsearch" / "web" / "static"


def _data_folders() -> set[str]:
    """The folders of the map's static files, as the data-only packages they ship as."""
    return {".".join(d.relative_to(REPO).parts) for d in [STATIC, *STATIC.rglob("*")]
            if d.is_dir() and any(f.is_file() for f in d.iterdir())}


def test_pyproject_lists_every_package_of_the_tree() -> None:
    """Packages are listed by hand (missions/ is mapped to mavsearch.missions, the map's
    static folders are data-only packages): a sub-package or a folder of static files
    left off the list would be missing from the wheel."""
    tool = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]
    listed = set(tool["setuptools"]["packages"])
    found = set(find_packages(str(REPO), include=["mavsearch*", "sim_autopilot*"]))
    assert _data_folders() >= {"mavsearch.web.static", "mavsearch.web.static.leaflet.images"}
    assert listed == found | {"mavsearch.missions"} | _data_folders()
    assert tool["setuptools"]["package-dir"] == {"mavsearch.missions": "missions"}


def _run(cmd: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert out.returncode == 0, f"{cmd}: exit {out.returncode}\n{out.stdout}\n{out.stderr}"
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    src.mkdir()
    junk = shutil.ignore_patterns("__pycache__", "*.egg-info")
    for name in SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=junk)
        else:
            shutil.copy2(REPO / name, src / name)
    dist = root / "dist"
    # Verbose, so the build backend's own warnings are in the output (a quiet pip hides
    # them): a package setuptools was not told of is a warning, not an error.
    build = _run([sys.executable, "-m", "pip", "wheel", "-v", "--no-deps", "-w", str(dist),
                  str(src)], cwd=root)
    wheels = list(dist.glob("mavsearch-*.whl"))
    assert len(wheels) == 1, wheels
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], cwd=root)  # no system site packages
    _run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", str(wheels[0])],
         cwd=root)
    work = root / "elsewhere"  # not the checkout: nothing of it on the path
    work.mkdir()
    return {"bin": venv / "bin", "work": work, "wheel": wheels[0],
            "build_log": build.stdout + build.stderr}


@pytest.mark.timeout(900)
def test_wheel_holds_the_scenarios_and_no_test_dependency(installed: dict[str, Any]) -> None:
    import zipfile

    names = zipfile.ZipFile(installed["wheel"]).namelist()
    assert "mavsearch/missions/demo.toml" in names
    assert "mavsearch/missions/paper-5.2-moving-targets.toml" in names
    # Every static file of the map (it works offline), and a build without warnings.
    static = {f.relative_to(REPO).as_posix() for f in STATIC.rglob("*") if f.is_file()}
    assert {"mavsearch/web/static/leaflet/leaflet.js",
            "mavsearch/web/static/leaflet/images/marker-icon.png"} <= static
    assert static <= set(names), static - set(names)
    log = installed["build_log"]
    assert "Building wheel for mavsearch" in log  # the verbose output is really there
    assert "BuildBackendWarning" not in log and "absent from the `packages`" not in log, log
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    requires = [line for line in zipfile.ZipFile(installed["wheel"]).read(meta).decode()
                .splitlines() if line.startswith("Requires-Dist:")]
    runtime = [r for r in requires if "extra ==" not in r]
    assert not any("mavsdk" in r.lower() for r in runtime), runtime
    assert any("mavsdk" in r.lower() and "extra == \"test\"" in r for r in requires), requires
    py = str(installed["bin"] / "python")
    where = _run([py, "-c", "import mavsearch.scenario as s; print(s.__file__)"],
                 cwd=installed["work"]).stdout.strip()
    assert where.startswith(str(installed["bin"].parent)), where
    missing = subprocess.run([py, "-c", "import mavsdk"], capture_output=True,
                             cwd=installed["work"])
    assert missing.returncode != 0  # a test extra, not installed by a plain install


@pytest.mark.timeout(900)
def test_installed_commands_run_from_anywhere(installed: dict[str, Any]) -> None:
    exe, work = str(installed["bin"] / "mavsearch"), installed["work"]
    assert _run([exe, "--version"], cwd=work).stdout.strip() == "mavsearch 0.1.0"
    listed = json.loads(_run([exe, "missions", "--json"], cwd=work).stdout)
    assert {m["name"] for m in listed} >= {"demo", "paper-5.2-moving-targets"}
    assert all(Path(m["file"]).is_relative_to(installed["bin"].parent) for m in listed)

    sim = json.loads(_run([exe, "simulate", "paper-5.2-moving-targets", "--steps", "5",
                           "--json"], cwd=work).stdout)
    assert sim["scenario"] == "paper-5.2-moving-targets"
    assert sim["steps"] == 5 and sim["uavs"] == 4

    demo = json.loads(_run([exe, "demo", "--speed", "50", "--steps", "3", "--json",
                            "--out", "demo-out"], cwd=work).stdout)
    assert demo["scenario"] == "demo" and demo["steps"] == 3
    assert demo["fly"]["speed_factor"] > 1
    assert {p.name for p in (work / "demo-out").iterdir()} >= {
        "summary.json", "timeline.csv", "map.png", "flight.jsonl"}

    # .plan needs nothing optional; KML needs the export extra, which a plain install
    # lacks: one line naming it, exit 2, no file.
    _run([exe, "export", "demo-out", "--format", "plan"], cwd=work)
    assert json.loads((work / "demo-out" / "uav1.plan").read_text())["fileType"] == "Plan"
    kml = subprocess.run([exe, "export", "demo-out", "--format", "kml"], cwd=work,
                         capture_output=True, text=True, timeout=120)
    assert kml.returncode == 2
    assert kml.stderr.strip() == ("mavsearch export: error: KML export needs simplekml: "
                                  "pip install 'mavsearch[export]'")
    assert not (work / "demo-out" / "run.kml").exists()
    # Every optional feature a plain install lacks says which extra it needs, and only that.
    for argv, extra in [(["export", "demo-out", "--format", "geojson"], "export"),
                        (["demo", "--web", "0", "--steps", "2"], "web"),
                        (["view", "demo-out"], "web"),
                        (["completion", "bash"], "completion"),
                        (["sweep", "demo", "--vary", "planner.policy=horizon,random",
                          "--seeds", "1", "--steps", "2", "--dask", "local"], "dask")]:
        got = subprocess.run([exe, *argv], cwd=work, capture_output=True, text=True,
                             timeout=120)
        err = got.stderr.strip()
        assert got.returncode == 2 and len(err.splitlines()) == 1, (argv, err)
        assert err.startswith(f"mavsearch {argv[0]}: error: "), err
        assert err.endswith(f"pip install 'mavsearch[{extra}]'"), err
    assert not (work / "demo-out" / "run.geojson").exists()


@pytest.mark.timeout(900)
def test_the_installed_map_serves_its_page_offline(installed: dict[str, Any]) -> None:
    """With the web extra beside it (a --target folder, so the venv stays a plain install
    for the other tests), the wheel's view serves the page, Leaflet and its images."""
    import urllib.request

    root = installed["bin"].parent.parent
    extra = root / "web-extra"
    if not extra.is_dir():
        _run([str(installed["bin"] / "python"), "-m", "pip", "install", "--quiet", "--target",
              str(extra), "aiohttp>=3.9"], cwd=root)
    work = installed["work"]
    out = work / "sim-out"
    _run([str(installed["bin"] / "mavsearch"), "simulate", "demo", "--steps", "5", "--out",
          str(out)], cwd=work)
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV",)}
    env["PYTHONPATH"] = str(extra)
    view = subprocess.Popen([str(installed["bin"] / "mavsearch"), "view", str(out), "--web",
                             "127.0.0.1:0"], cwd=work, env=env, text=True,
                            stderr=subprocess.PIPE)
    try:
        assert view.stderr is not None
        line = view.stderr.readline()  # "replay of DIR: http://127.0.0.1:PORT/ (Ctrl-C ...)"
        assert "http://" in line, line + (view.stderr.read() if view.poll() is not None else "")
        url = line[line.index("http://"):].split()[0]
        for path in ("", "static/app.js", "static/app.css", "static/leaflet/leaflet.js",
                     "static/leaflet/leaflet.css", "static/leaflet/images/layers.png"):
            with urllib.request.urlopen(url + path, timeout=60) as r:
                assert r.status == 200 and len(r.read()) > 100, path
        with urllib.request.urlopen(url + "api/replay", timeout=60) as r:
            assert len(json.loads(r.read())) == 5
    finally:
        view.send_signal(signal.SIGINT)
        try:
            code = view.wait(60)
        except subprocess.TimeoutExpired:
            view.kill()
            code = view.wait()
    assert code == 0
