"""The wheel carries its defaults: built from the sdist, installed into a fresh venv, run from an empty folder.

The new venv holds only the wheel; the dependencies come from the project venv's site-packages through a
`.pth` line (no download), while the checkout is on no path: its editable-install hooks are not copied, the
commands run from empty temporary folders, and `twin` must import from the new venv. Oracles: the
repository's own `config/` and `fmus/` files, read directly.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import time
import tomllib
import urllib.request
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from tests.conftest import PREFIX, ServiceProcess, free_port, get_json, raw_session, stop_service, wait_ready
from tests.contract_texts import CLASSIC_GLOSS
from tests.test_service import order

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
DIST_NAME = "finishing_cell"
# Build products, caches and secrets planted in the unpacked sdist before the wheel is built from it.
DECOYS = ("config/__pycache__/cell.cpython-311.pyc", "config/certs/cell-key.pem", "config/.cell.toml.swp",
          "fmus/drying/build/model.o", "fmus/drying/drying.fmu", "fmus/common/__pycache__/x.pyc")
ONE_STEP_PLAN = """plan toe-brush
  upper leather
  brush   hard    speed=500rpm  wax=filling  force=20N  paths=toe
end
"""


def _pins() -> dict[str, str]:
    pins: dict[str, str] = {}
    for line in (REPO / "requirements" / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[canonicalize_name(name)] = version
    return pins


def test_the_lock_pins_every_requirement_within_pyproject_and_the_venv_has_them() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    pins = _pins()
    assert pins and all(pins.values())  # nothing but NAME==VERSION lines
    for text in [*project["dependencies"], *project["optional-dependencies"]["test"]]:
        req = Requirement(text)
        name = canonicalize_name(req.name)
        assert name in pins, f"{name} is not in requirements/constraints.txt: run ./scripts/lock.sh"
        assert req.specifier.contains(pins[name], prereleases=True), (text, pins[name])
    ruff = next(Requirement(t) for t in project["optional-dependencies"]["test"] if t.startswith("ruff"))
    assert [s.operator for s in ruff.specifier] == ["=="]  # CI's `ruff check .` must not change by the day
    installed = {name: importlib.metadata.version(name) for name in pins}
    assert {n: v for n, v in installed.items() if v != pins[n]} == {}, "install with -c requirements/constraints.txt"


@dataclass(frozen=True)
class Install:
    root: Path
    wheel: Path
    venv: Path
    site: Path
    env: dict[str, str]

    @property
    def python(self) -> Path:
        return self.venv / "bin" / "python"

    @property
    def script(self) -> Path:
        return self.venv / "bin" / "finishing-cell"

    def run(self, cwd: Path, *args: str, timeout: float = 240.0) -> subprocess.CompletedProcess[str]:
        """`finishing-cell ARGS` through the new venv's console script, in `cwd`."""
        return subprocess.run([str(self.script), *args], cwd=cwd, env=self.env, capture_output=True, text=True,
                              timeout=timeout)


def _check(cmd: list[str], cwd: Path, timeout: float = 300.0) -> str:
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(cmd)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r.stdout


def _repo_files(folder: Path) -> dict[str, bytes]:
    """The repository's files under `folder` as git tracks them (no caches, no build products)."""
    listed = _check(["git", "ls-files", "-z", "--", str(folder.relative_to(REPO))], REPO).split("\0")
    return {str(Path(f).relative_to(folder.relative_to(REPO))): (REPO / f).read_bytes() for f in listed if f}


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Install]:
    root = tmp_path_factory.mktemp("install")
    dist = root / "dist"
    # The sdist through setuptools' own PEP 517 hook, then the wheel from the unpacked sdist: both MANIFEST.in
    # and the build step that copies the defaults are exercised, as for a package index's users.
    sdist = dist / _check([sys.executable, "-c", "import setuptools.build_meta as b, sys; "
                                                 "print(b.build_sdist(sys.argv[1]))", str(dist)], REPO).split()[-1]
    with tarfile.open(sdist) as tar:
        tar.extractall(root / "src", filter="data")
    (unpacked,) = (root / "src").iterdir()
    for decoy in DECOYS:  # what a developer's tree may hold: never in the wheel (nor in `config export`)
        (unpacked / decoy).parent.mkdir(parents=True, exist_ok=True)
        (unpacked / decoy).write_bytes(b"not for the wheel\n")
    _check([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", str(dist),
            str(unpacked)], root)
    (wheel,) = dist.glob(f"{DIST_NAME}-*.whl")

    venv = root / "venv"
    _check([sys.executable, "-m", "venv", "--without-pip", str(venv)], root)
    _check([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "--quiet",
            "--no-deps", "--no-index", str(wheel)], root)
    site = Path(_check([str(venv / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                       root).strip())
    # The project venv's packages, without its editable hook for this checkout (which would put the
    # checkout's `twin` and `plant_bridge` within reach): a path line, then its other .pth files (cmeel's).
    project_site = Path(sysconfig.get_path("purelib"))
    (site / "00-project-site-packages.pth").write_text(f"{project_site}\n")
    for pth in project_site.glob("*.pth"):
        if not pth.name.startswith("__editable__") and pth.name != "distutils-precedence.pth":
            shutil.copy2(pth, site / pth.name)

    env = {k: v for k, v in os.environ.items()
           if k not in {"PYTHONPATH", "FINISHING_CELL_CONFIG", "VIRTUAL_ENV", "PYTHONHOME"}}
    env.update(PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}", VIRTUAL_ENV=str(venv), PYTHONNOUSERSITE="1",
               FINISHING_CELL_CACHE=str(root / "cache"))
    yield Install(root, wheel, venv, site, env)


def test_the_wheel_holds_packages_only_and_imports_from_the_new_venv(installed: Install, tmp_path: Path) -> None:
    names = zipfile.ZipFile(installed.wheel).namelist()
    assert {n.split("/")[0] for n in names} == {"twin", "plant_bridge", f"{DIST_NAME}-0.1.0.dist-info"}
    assert not [n for n in names if "__pycache__" in n or n.endswith((".pyc", ".fmu", ".so", ".o", ".pem", ".swp"))]
    shipped = {n for n in names if n.startswith("twin/_defaults/")}
    assert {f"twin/_defaults/{d}" for d in DECOYS}.isdisjoint(shipped)
    assert {f"twin/_defaults/config/{f}" for f in _repo_files(REPO / "config")} <= shipped
    probe = ("import json, pinocchio, zenoh, twin, plant_bridge\n"
             "from twin.cell import default_config_dir\n"
             "from twin.fmu.config import default_sources_dir\n"
             "print(json.dumps({'twin': twin.__file__, 'plant_bridge': plant_bridge.__file__, "
             "'zenoh': zenoh.__file__, 'config': str(default_config_dir()), 'fmus': str(default_sources_dir())}))")
    r = subprocess.run([str(installed.python), "-c", probe], cwd=tmp_path, env=installed.env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    where = {k: Path(v).resolve() for k, v in json.loads(r.stdout).items()}
    for name in ("twin", "plant_bridge", "config", "fmus"):
        assert where[name].is_relative_to(installed.site.resolve()), (name, where[name])
        assert not where[name].is_relative_to(REPO), (name, where[name])
    assert (where["config"] / "cell.toml").is_file() and (where["fmus"] / "common").is_dir()
    assert not where["zenoh"].is_relative_to(installed.venv.resolve())  # a dependency, from the project venv


def test_plan_check_knows_the_default_cell(installed: Install, tmp_path: Path) -> None:
    (tmp_path / "classic-gloss.plan").write_text(CLASSIC_GLOSS)
    (tmp_path / "bad.plan").write_text(CLASSIC_GLOSS.replace("cream   sponge", "cream   scrubber"))
    good = installed.run(tmp_path, "plan", "check", "--json", "classic-gloss.plan")
    assert good.returncode == 0, good.stderr
    result = json.loads(good.stdout)
    assert result["ok"] is True and [p["name"] for p in result["files"][0]["plans"]] == ["classic-gloss"]
    bad = installed.run(tmp_path, "plan", "check", "bad.plan")
    assert bad.returncode == 1
    first = bad.stdout.splitlines()[0]
    assert first.startswith("bad.plan:3:11: unknown tool 'scrubber'")
    cream_tools = [name for name, tool in tomllib.loads((REPO / "config" / "cell.toml").read_text())["tools"].items()
                   if tool.get("kind") == "sponge"]
    assert cream_tools and all(t in first for t in cream_tools)  # the packaged cell's sponge, named as the fix


def test_fmus_build_compiles_the_packaged_sources(installed: Install, tmp_path: Path) -> None:
    r = installed.run(tmp_path, "fmus", "build", "--json")
    assert r.returncode == 0, r.stderr
    paths = {unit: Path(p) for unit, p in json.loads(r.stdout).items()}
    sources = REPO / "fmus"
    assert set(paths) == {d.name for d in sources.iterdir() if (d / "modelDescription.xml").is_file()}
    for unit, path in paths.items():
        assert path.is_relative_to(installed.root / "cache") and validate_fmu(str(path)) == [], unit
        with zipfile.ZipFile(path) as fmu:
            assert fmu.read("modelDescription.xml") == (sources / unit / "modelDescription.xml").read_bytes()
            assert fmu.read("sources/model.c") == (sources / unit / "sources" / "model.c").read_bytes()


def test_optimise_one_step_writes_the_report_and_module(installed: Install, tmp_path: Path) -> None:
    (tmp_path / "toe.plan").write_text(ONE_STEP_PLAN)
    r = installed.run(tmp_path, "optimise", "--model", "oxford", "--size", "42", "--plan", "toe.plan",
                      "--out", "out", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["feasible"] is True
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    robot = tomllib.loads((REPO / "config" / "robot.toml").read_text())
    assert report["robot"] == robot["name"]
    assert [(p["path"], p["tool"], p["feasible"]) for p in report["paths"]] == [("toe", "hard-brush", True)]
    assert len(list((tmp_path / "out").glob("*.mod"))) == 1


def test_calibrate_frame_dry_run_fits_the_packaged_marks(installed: Install, tmp_path: Path) -> None:
    machine = tomllib.loads((REPO / "config" / "cell.toml").read_text())["machines"]["cream-machine"]
    assert machine["quaternion"] == [1.0, 0.0, 0.0, 0.0]  # so the marks in the base frame are position + mark
    shift = np.array([0.002, -0.001, 0.0])
    measured = [np.asarray(machine["position"]) + shift + np.asarray(m) for m in machine["marks"]]
    r = installed.run(tmp_path, "calibrate", "frame", "--machine", "cream-machine", "--measured",
                      *(",".join(f"{v:.6f}" for v in p) for p in measured), "--dry-run", "--json",
                      "--state", "state")
    assert r.returncode == 0, r.stderr
    fit = json.loads(r.stdout)
    assert fit["stored"] is False and not [p for p in (tmp_path / "state").rglob("*") if p.is_file()]
    assert np.allclose(fit["position"], np.asarray(machine["position"]) + shift, atol=1e-5)
    assert np.allclose(np.abs(fit["quaternion"]), [1.0, 0.0, 0.0, 0.0], atol=1e-5)


def test_config_export_writes_the_defaults_and_keeps_an_engineers_edits(installed: Install, tmp_path: Path) -> None:
    expected = _repo_files(REPO / "config")
    out = tmp_path / "my-cell"
    r = installed.run(tmp_path, "config", "export", "my-cell")
    assert r.returncode == 0, r.stderr
    written = {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert written == expected
    assert all(name in r.stdout for name in expected)
    cell = out / "cell.toml"
    cell.write_text(cell.read_text().replace('id = "cell-1"', 'id = "cell-7"'))
    again = installed.run(tmp_path, "config", "export", "my-cell")
    assert again.returncode != 0 and again.stderr.count("\n") == 1 and "--force" in again.stderr
    assert 'id = "cell-7"' in cell.read_text()
    forced = installed.run(tmp_path, "config", "export", "my-cell", "--force")
    assert forced.returncode == 0, forced.stderr
    assert cell.read_bytes() == expected["cell.toml"]
    # --config DIR overrides the packaged defaults: a plan added to the exported library is listed with it only.
    (out / "plans" / "toe-brush.plan").write_text(ONE_STEP_PLAN)
    names = {}
    for label, extra in (("packaged", ()), ("exported", ("--config", "my-cell"))):
        listed = installed.run(tmp_path, "plan", "list", "--json", *extra)
        assert listed.returncode == 0, listed.stderr
        names[label] = {p["name"] for p in json.loads(listed.stdout)}
    assert "toe-brush" not in names["packaged"] and names["exported"] == names["packaged"] | {"toe-brush"}


def test_up_sim_serves_the_page_and_finishes_an_order(installed: Install, tmp_path: Path) -> None:
    port, ui_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_path = installed.root / f"up-{port}.log"
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    proc = subprocess.Popen([str(installed.script), "up", "--sim", "--duration", "280", "--time-scale", "300",
                             "--ui", str(ui_port), "--opcua-port", "0", "--listen", endpoint, "--state", "state"],
                            cwd=run_dir, env=installed.env, stdout=log_path.open("wb"), stderr=subprocess.STDOUT)
    svc = ServiceProcess(proc, endpoint, log_path)
    session = raw_session(connect=[endpoint])
    try:
        wait_ready(svc, session, timeout=90)
        static = REPO / "plant_bridge" / "ui" / "static"
        for url, source in (("/", static / "index.html"), ("/static/vendor/three-cell.min.js",
                                                            static / "vendor" / "three-cell.min.js")):
            with urllib.request.urlopen(f"http://127.0.0.1:{ui_port}{url}", timeout=10) as page:
                assert page.status == 200 and page.read() == source.read_bytes(), url
        session.put(f"{PREFIX}/mes/orders/INSTALL-1", json.dumps(order("INSTALL-1", pair=False)).encode())
        deadline = time.monotonic() + 150
        seen: list[str] = []
        while time.monotonic() < deadline and svc.alive():
            statuses = get_json(session, f"{PREFIX}/orders/INSTALL-1/status", timeout=1.0)
            if statuses and (not seen or seen[-1] != statuses[0]["state"]):
                seen.append(statuses[0]["state"])
            if seen and seen[-1] in {"done", "failed", "rejected"}:
                break
            time.sleep(0.2)
        assert seen and seen[-1] == "done", f"saw {seen}:\n{svc.log()[-4000:]}"
        assert stop_service(svc) == 0, svc.log()[-4000:]
    finally:
        session.close()
        if svc.alive():
            proc.kill()
            proc.wait()
