"""The DVC pipeline end to end on the tiny profile, in a throw-away git copy of the repo.

What is checked is DVC's contract with the stage code: each stage reruns exactly when one of its
declared deps or params changes (and only then), results survive ``dvc push`` / ``git clone`` /
``dvc pull``, outputs do not depend on ``compute.*``, and killed stages or dask workers never leave
something DVC could cache as finished.

One module-scoped copy is reproduced once.  Tests that change a dependency leave the copy
reproduced in its new state (changes accumulate; each test takes the lock it finds as its
baseline), because restoring is a full rerun: stages with ``cache: false`` outs (metrics) never
enter DVC's run cache.  Tests that change nothing DVC tracks put params back byte for byte.  The
evaluate section is shrunk below the tiny profile (``EVALUATE_OVERRIDES``): at the tiny profile's
own settings evaluate alone takes ~2 min per run on 2 cores.  Until ``stages/evaluate.py`` exists
the pipeline is exercised up to ``train``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import yaml

from pipeline.grasps.contact_graspnet import available as cgn_available
from tests.conftest import REPO, TINY_PROFILE, box_obj, prism_obj

pytestmark = pytest.mark.slow

VENV_BIN = REPO / ".venv" / "bin"
ALL_STAGES = ("render", "score", "optimum", "samples", "train", "evaluate")
# stages whose outs must be byte-identical across worker counts (evaluate's plots may embed dates)
DETERMINISTIC = ("render", "score", "optimum", "samples", "train")
MESHES = {
    "box_a.obj": box_obj((2.5, 2.5, 5.0)),
    "box_b.obj": box_obj((4.0, 2.0, 2.5)),
    "prism.obj": prism_obj(2.5, 4.0),
    "box_c.obj": box_obj((2.0, 3.0, 3.0)),
}
# evaluate at the smallest settings that still run every method (tiny profile: ~130 s -> ~7 s)
EVALUATE_OVERRIDES = {
    "trials": 1,
    "oracle_views": 1,
    "correlation_views": 10,
    "declutter_rounds": 0,
    "bootstrap": 100,
    "detectors": ["antipodal"],
}
RUNNING = re.compile(r"Running stage '([^']+)'")
CACHED = re.compile(r"Stage '([^']+)' is cached")


# --- helpers ---------------------------------------------------------------------------------


def env_for(root: Path) -> dict[str, str]:
    """Subprocess env: the main venv's tools, headless GL, and the copy's code first on sys.path
    (the venv's editable install points at /work/main, which others may be editing)."""
    env = dict(os.environ)
    env.update(
        PATH=f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}",
        MUJOCO_GL="egl",
        PYOPENGL_PLATFORM="egl",
        PYTHONPATH=str(root),
        DVC_NO_ANALYTICS="1",
        GIT_AUTHOR_NAME="mvp-tests",
        GIT_AUTHOR_EMAIL="mvp-tests@example.invalid",
        GIT_COMMITTER_NAME="mvp-tests",
        GIT_COMMITTER_EMAIL="mvp-tests@example.invalid",
    )
    return env


def sh(
    root: Path, *args: str, check: bool = True, timeout: float = 600
) -> subprocess.CompletedProcess:
    res = subprocess.run(
        list(args), cwd=root, env=env_for(root), capture_output=True, text=True, timeout=timeout
    )
    if check and res.returncode != 0:
        raise AssertionError(
            f"`{' '.join(args)}` exited {res.returncode} in {root}\n"
            f"--- stdout ---\n{res.stdout[-4000:]}\n--- stderr ---\n{res.stderr[-4000:]}"
        )
    return res


class Pipeline:
    """The temporary repo copy and the DVC targets that exist in it."""

    def __init__(self, root: Path):
        self.root = root
        self.has_evaluate = (root / "stages" / "evaluate.py").is_file()
        self.stages = ALL_STAGES if self.has_evaluate else ALL_STAGES[:-1]
        self.targets = [] if self.has_evaluate else [self.stages[-1]]

    def repro(self, *flags: str, targets: list[str] | None = None) -> tuple[set[str], set[str]]:
        """Run ``dvc repro``; return (stages that ran their command, stages restored from the
        run cache)."""
        res = sh(self.root, "dvc", "repro", *flags, *(self.targets if targets is None else targets))
        out = res.stdout + res.stderr
        return set(RUNNING.findall(out)), set(CACHED.findall(out))

    def status(self) -> dict:
        args = ["dvc", "status", "--json"]
        if self.targets:
            args += ["--with-deps", *self.targets]
        res = sh(self.root, *args)
        return json.loads(res.stdout or "{}")

    def lock(self) -> dict:
        return yaml.safe_load((self.root / "dvc.lock").read_text())["stages"]

    def params(self) -> dict:
        return yaml.safe_load((self.root / "params.yaml").read_text())

    def set_params(self, **dotted) -> None:
        """``set_params(**{"scoring.top_k": 3})``."""
        raw = self.params()
        for key, value in dotted.items():
            sec, name = key.split(".")
            raw[sec][name] = value
        (self.root / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))

    def recover(self) -> None:
        """After a failed test: bring outputs in line with the current params and meshes."""
        if self.status() != {}:
            self.repro()


def out_hashes(lock: dict, stages=DETERMINISTIC) -> dict[str, str]:
    """{out path: md5} of the cached outs of the given stages in a dvc.lock 'stages' mapping."""
    return {o["path"]: o["md5"] for s in stages if s in lock for o in lock[s].get("outs", [])}


def fingerprint(entry: dict) -> tuple:
    """What decides whether DVC reruns a stage: its deps' hashes and its params' values."""
    deps = tuple(sorted((d["path"], d["md5"]) for d in entry.get("deps", [])))
    params = json.dumps(entry.get("params", {}), sort_keys=True)
    return deps, params


def copy_repo(dst: Path) -> None:
    """Tracked + untracked-but-not-ignored files of the working tree (what a commit would hold)."""
    files = (
        subprocess.run(
            [
                "git",
                "-C",
                str(REPO),
                "ls-files",
                "-z",
                "--cached",
                "--others",
                "--exclude-standard",
            ],
            check=True,
            capture_output=True,
        )
        .stdout.decode()
        .split("\0")
    )
    for rel in filter(None, files):
        src = REPO / rel
        if not src.is_file():  # deleted in the working tree but still in the index
            continue
        (dst / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst / rel)


def copy_repo_with_meshes(dst: Path) -> None:
    """``copy_repo``, plus the tiny test meshes under ``tests/meshes`` (``objects.mesh_dir``)."""
    copy_repo(dst)
    meshes = dst / "tests" / "meshes"
    meshes.mkdir(parents=True, exist_ok=True)
    for name, text in MESHES.items():
        (meshes / name).write_text(text)


def commit_copy(root: Path, message: str) -> None:
    """Make the copy a git repository of its own with everything committed, as DVC wants it."""
    sh(root, "git", "init", "-q", "-b", "main")
    sh(root, "git", "add", "-A")
    sh(root, "git", "commit", "-q", "-m", message)


# --- fixtures --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory) -> Pipeline:
    root = tmp_path_factory.mktemp("pipeline") / "repo"
    root.mkdir()
    copy_repo_with_meshes(root)
    raw = yaml.safe_load(TINY_PROFILE.read_text())
    raw["objects"]["mesh_dir"] = "tests/meshes"
    raw["evaluate"].update(EVALUATE_OVERRIDES)
    (root / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    commit_copy(root, "tiny profile copy")
    p = Pipeline(root)
    t0 = time.perf_counter()
    ran, _ = p.repro()
    print(f"first dvc repro ({', '.join(p.stages)}): {time.perf_counter() - t0:.1f} s")
    assert ran == set(p.stages)
    # commit what a user would commit after a repro (dvc.lock, .gitignore files)
    sh(root, "git", "add", "-A")
    sh(root, "git", "commit", "-q", "-m", "repro")
    return p


@pytest.fixture
def scratch(pipeline: Pipeline) -> Pipeline:
    """The shared copy, brought up to date first (a failed earlier test may have left it stale)."""
    pipeline.recover()
    return pipeline


# --- change detection ------------------------------------------------------------------------


def test_nothing_changed_is_a_noop(pipeline):
    assert pipeline.status() == {}
    before = pipeline.lock()
    ran, cached = pipeline.repro()
    assert ran == set() and cached == set()
    assert pipeline.lock() == before


def _expected_reruns(before: dict, after: dict, stages) -> set[str]:
    return {s for s in stages if fingerprint(before[s]) != fingerprint(after[s])}


def test_scoring_param_reruns_score_onward_not_render(scratch):
    p = scratch
    before = p.lock()
    p.set_params(**{"scoring.top_k": p.params()["scoring"]["top_k"] - 3})
    status = p.status()
    assert "score" in status and "render" not in status, status
    ran, _ = p.repro()
    after = p.lock()
    assert "score" in ran and "render" not in ran, ran
    assert after["render"] == before["render"]
    # downstream stages ran exactly when their inputs changed (a stage whose deps came out
    # byte-identical is legitimately skipped)
    assert ran == _expected_reruns(before, after, p.stages), ran
    assert after["score"]["outs"] != before["score"]["outs"], "top_k should change the scores"
    assert p.status() == {}


def test_train_param_reruns_only_train_and_evaluate(scratch):
    p = scratch
    before = p.lock()
    p.set_params(**{"train.epochs": p.params()["train"]["epochs"] + 1})
    status = p.status()
    assert "train" in status and not {"render", "score", "optimum", "samples"} & status.keys()
    ran, _ = p.repro()
    assert ran == {"train", "evaluate"} & set(p.stages), ran
    after = p.lock()
    for s in ("render", "score", "optimum", "samples"):
        assert after[s] == before[s], s
    assert out_hashes(after, ["train"]) != out_hashes(before, ["train"])


def test_editing_a_mesh_reruns_from_render(scratch):
    p = scratch
    before = p.lock()
    (p.root / "tests" / "meshes" / "box_c.obj").write_text(box_obj((2.0, 3.0, 3.5)))
    status = p.status()
    assert "render" in status, status
    ran, _ = p.repro()
    assert "render" in ran
    # the object id follows the mesh bytes: every downstream artifact changes
    assert ran == set(p.stages), ran
    assert out_hashes(p.lock(), ["render"]) != out_hashes(before, ["render"])


@pytest.mark.skipif(
    os.environ.get("MVP_REQUIRE_CGN") != "1" and not cgn_available(),
    reason="the optional cgn extra is not installed (`make setup-cgn`)",
)
def test_exp_run_with_contact_graspnet_quality_rescores_and_relabels(scratch):
    """`dvc exp run -S scoring.quality=contact_graspnet`: the learned detector labels the views
    (issue 16): score onward reruns, render does not, and every object gets an optimum."""
    p = scratch
    before = p.lock()
    t0 = time.perf_counter()
    res = sh(p.root, "dvc", "exp", "run", "-S", "scoring.quality=contact_graspnet", *p.targets)
    print(f"dvc exp run (contact_graspnet quality): {time.perf_counter() - t0:.1f} s")
    ran = set(RUNNING.findall(res.stdout + res.stderr))
    try:
        after = p.lock()
        assert "score" in ran and "render" not in ran, ran
        assert after["render"] == before["render"]
        assert out_hashes(after, ["score"]) != out_hashes(before, ["score"])
        assert after["score"]["params"]["params.yaml"]["scoring"]["quality"] == "contact_graspnet"
        optima = json.loads((p.root / "data" / "optima.json").read_text())
        assert len(optima) == len(MESHES)
        assert all(o["status"] in ("ok", "fallback") for o in optima.values()), optima
    finally:  # back to the committed params and outputs for the other tests
        sh(p.root, "git", "checkout", "--", ".")
        sh(p.root, "dvc", "checkout", "-q", "-f")
    assert p.status() == {}


# --- remote round trip -----------------------------------------------------------------------


def test_push_clone_pull_is_clean_and_noop(pipeline, tmp_path):
    p = pipeline
    assert p.status() == {}
    remote = tmp_path / "remote"
    sh(p.root, "dvc", "remote", "add", "-d", "-f", "local", str(remote))
    sh(p.root, "git", "add", "-A")
    sh(p.root, "git", "commit", "-q", "-m", "local remote", "--allow-empty")
    sh(p.root, "dvc", "push", *p.targets)
    assert any(remote.rglob("*")), "dvc push wrote nothing to the remote"
    clone = tmp_path / "clone"
    sh(tmp_path, "git", "clone", "-q", str(p.root), str(clone))
    sh(clone, "dvc", "pull", *p.targets)
    clone_p = Pipeline(clone)
    assert clone_p.status() == {}, (
        "a fresh clone + dvc pull is not up to date; outputs with `cache: false` (metrics, "
        "reports, DVCLive plots) must be committed to git, not git-ignored"
    )
    ran, cached = clone_p.repro()
    assert ran == set() and cached == set(), (ran, cached)
    assert out_hashes(clone_p.lock(), p.stages) == out_hashes(p.lock(), p.stages)


# --- reproducibility -------------------------------------------------------------------------


def test_outputs_do_not_depend_on_workers(scratch):
    p = scratch
    reference = out_hashes(p.lock())  # produced with the tiny profile's synchronous scheduler
    assert set(reference) >= {"data/views", "data/scores", "data/optima.json", "models/mvpnet.pt"}
    original = (p.root / "params.yaml").read_text()
    hashes = {}
    try:
        for workers in (1, 2):
            p.set_params(**{"compute.scheduler": "local", "compute.workers": workers})
            assert p.status() == {}, "compute.* must not be a DVC dependency"
            # 1 worker: everything up to train forced (train is compared with the reference
            # training); 2 workers: only the dask stages forced, train must then stay up to date.
            # evaluate is never forced: its JSON holds wall-clock timings.
            last = "train" if workers == 1 else "samples"
            ran, _ = p.repro("--force", targets=[last])
            assert ran == set(DETERMINISTIC[: DETERMINISTIC.index(last) + 1]), ran
            hashes[workers] = out_hashes(p.lock())
    finally:
        (p.root / "params.yaml").write_text(original)
    diff = {
        k: (reference[k], hashes[1].get(k), hashes[2].get(k))
        for k in reference
        if not reference[k] == hashes[1].get(k) == hashes[2].get(k)
    }
    assert not diff, f"outs differ between synchronous / 1 worker / 2 workers: {diff}"
    assert p.status() == {}, "identical outs, so evaluate must still be up to date"


# --- faults ----------------------------------------------------------------------------------


def _stale_temporaries(root: Path) -> list[Path]:
    return [q for q in (root / "data").rglob(".*.tmp-*")] + list((root / "models").glob(".*.tmp-*"))


def test_killed_render_leaves_nothing_dvc_could_cache(scratch):
    p = scratch
    good = p.lock()["render"]["outs"]
    original = (p.root / "params.yaml").read_text()
    # a render many seconds long (3000 views per object: ~15 s on 2 cores), exactly what
    # `dvc repro` would start; killed 1 s into rendering
    p.set_params(**{"render.n_views": 3000})
    proc = subprocess.Popen(
        ["mvp", "render", "--out", "data/views", "--params", "params.yaml"],
        cwd=p.root,
        env=env_for(p.root),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    started = threading.Event()

    def watch():  # tqdm's first "render:" line on stderr = the views are being rendered
        seen = b""
        for chunk in iter(lambda: proc.stderr.read(64), b""):
            seen = seen[-64:] + chunk
            if b"render:" in seen:
                started.set()

    threading.Thread(target=watch, daemon=True).start()
    assert started.wait(60), "mvp render never started rendering"
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(30)
    assert proc.returncode == -signal.SIGKILL, "render finished before it could be killed"
    # whatever was left is either the old, complete output or nothing: never a partial
    views = p.root / "data" / "views"
    (p.root / "params.yaml").write_text(original)
    status = p.status()
    if views.exists():
        assert status == {}, f"data/views changed by a killed run: {status}"
    else:
        assert list(status) == ["render"], status
    # rerun the stage itself (forced: the stage code runs even if DVC could skip it): same
    # bytes as before the kill, and no temporaries of the killed run left behind
    res = sh(p.root, "dvc", "repro", "--force", "--single-item", "render")
    assert RUNNING.findall(res.stdout + res.stderr) == ["render"]
    assert p.lock()["render"]["outs"] == good
    ran, _ = p.repro()
    assert ran == set(), ran
    assert not _stale_temporaries(p.root)
    assert p.status() == {}


def test_killed_dask_worker_retries_or_fails_loudly(tmp_path, mesh_dir):
    """Kill a worker process while it renders: every object must come out, or an error."""
    import numpy as np
    import zarr
    from dask.distributed import KilledWorker, LocalCluster

    from pipeline.config import parse_params
    from pipeline.errors import MvpError
    from pipeline.parallel import WORKER_ENV
    from pipeline.render import render_all
    from pipeline.sim.catalog import build_catalog
    from tests.conftest import tiny_params

    n_views = 400  # ~1.5 s of rendering per object: the kill lands inside a task
    params = parse_params(tiny_params(mesh_dir, render__n_views=n_views))
    cluster = LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        env=dict(WORKER_ENV),
    )
    killed: list[int] = []

    def assassin():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            for ws in list(cluster.scheduler.workers.values()):
                if ws.processing:
                    time.sleep(0.3)  # well inside the task
                    os.kill(ws.pid, signal.SIGKILL)
                    killed.append(ws.pid)
                    return
            time.sleep(0.05)

    out = tmp_path / "views"
    compute = params.compute.model_copy(update={"scheduler": cluster.scheduler_address})
    thread = threading.Thread(target=assassin, daemon=True)
    thread.start()
    error: BaseException | None = None
    try:
        ids = render_all(params, out, compute)
    except Exception as err:  # a clear failure is an acceptable outcome
        error = err
    finally:
        thread.join(5)
        cluster.close()
    assert killed, "no worker was ever busy: the test did not kill anything"
    catalog = [o.object_id for o in build_catalog(params.objects)]
    print(f"killed worker pid {killed[0]}: " + (f"failed with {error!r}" if error else "retried"))
    if error is not None:
        assert not out.exists(), "a failed render must leave no output"
        assert isinstance(error, (KilledWorker, MvpError)), repr(error)
        return
    assert ids == catalog
    root = zarr.open_group(str(out), mode="r")
    assert list(root.attrs["objects"]) == catalog
    for oid in catalog:
        g = root[oid]
        assert g["cam_pose"].shape == (n_views, 7)
        assert np.all(np.asarray(g["obj_count"]) > 0), f"{oid}: views without the object"
