"""balero.parallel: one map, in this process, in local loky processes, or on a Dask cluster, with the same results.

The study and ``balero learn`` are run small (H = 2, a few VB iterations, two restarts, one rollout per template,
a cheap catch-conditioned search, 1 s movements) so that each comparison stays well under a minute on 2 cores.
"""

import json
import os
import sys
from pathlib import Path

import distributed  # the dask extra is part of the test set-up: a missing one must fail, not skip
import joblib
import numpy as np
import pytest

from balero.cli import main
from balero.parallel import active_backend, imap, parallel_map


def _pid_and_square(x):
    return os.getpid(), x * x


_CALLS = []
_KEPT = []


def _keeps_a_cache_then_pid(x):
    """A task whose worker, at its second task (loky measures a worker's reference size after its first), keeps
    400 MiB, as a study worker keeps its Drake diagrams; then a quarter of a second's work."""
    import time

    _CALLS.append(x)
    if len(_CALLS) == 2:
        _KEPT.append(np.ones(400 * 2 ** 20 // 8))
    time.sleep(0.25)
    return os.getpid()


def _fails_on_2(x):
    if x == 2:
        raise ValueError(f"task {x} failed")
    return x


# ------------------------------------------------------------------------------------------------ the map
def test_results_come_back_in_the_tasks_order_whatever_the_start_order():
    tasks = list(range(7))
    expected = [x * x for x in tasks]
    assert [r for _, r in parallel_map(_pid_and_square, tasks, 1)] == expected
    local = parallel_map(_pid_and_square, tasks, 2, order=tasks[::-1])
    assert [r for _, r in local] == expected
    assert os.getpid() not in {pid for pid, _ in local}  # jobs=2 ran in worker processes
    assert sorted(i for i, _ in imap(_pid_and_square, tasks, 2)) == tasks


def test_jobs_1_runs_in_this_process():
    assert {pid for pid, _ in parallel_map(_pid_and_square, range(3), 1)} == {os.getpid()}


def test_an_active_joblib_backend_is_honoured_over_jobs():
    assert active_backend() == (False, None)
    with joblib.parallel_config(backend="threading", n_jobs=2):
        assert active_backend() == (True, 2)
        # threads: every task in this process, though jobs=2 would otherwise start loky processes
        assert {pid for pid, _ in parallel_map(_pid_and_square, range(4), 2)} == {os.getpid()}


def test_a_worker_that_keeps_a_large_cache_keeps_working():
    """loky replaces a worker that grew by 300 MB as leaking (and warns that a worker stopped); balero's workers
    keep their caches on purpose, so the allowance is raised (balero.parallel.WORKER_CACHE_ALLOWANCE): the same
    two workers run every task."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pids = parallel_map(_keeps_a_cache_then_pid, range(24), jobs=2)
    assert len(set(pids)) <= 2
    assert not [w for w in caught if "worker stopped" in str(w.message)]


def test_order_must_be_a_permutation():
    with pytest.raises(ValueError, match="permutation"):
        parallel_map(_pid_and_square, range(3), 2, order=[0, 0, 1])


def test_a_workers_error_reaches_the_caller():
    with pytest.raises(ValueError, match="task 2 failed"):
        parallel_map(_fails_on_2, [1, 2, 3], 2)


# ------------------------------------------------------------------------------- the same study anywhere
@pytest.fixture(scope="module")
def cluster():
    """A real Dask cluster in this machine: two worker processes of one thread each."""
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None) as c:
        yield c


def _small_dataset():
    sys.path.insert(0, str(Path(__file__).parent))
    from test_study import _tiny_dataset

    data = _tiny_dataset()
    data.sequences = [s[:200] for s in data.sequences]  # 1 s movements: the rollouts dominate the time
    data.cup_paths = [c[:200] for c in data.cup_paths]
    return data


def _study(out, jobs):
    from balero.study import StudyConfig, run_study

    config = StudyConfig(out=str(out), hidden_dim=2, n_components=(2,), n_init=2, max_iter=5, n_rollouts=1,
                         n_member_replays=0, jobs=jobs, replays=False, progress=False,
                         conditioning={"popsize": 4, "max_generations": 2, "noise_scales": [1.0],
                                       "prediction_step": 5e-3})
    return run_study(config, dataset=_small_dataset())


def _comparable(value):
    """The report without what depends on the run's wall time or its settings of where to run (as JSON text, so
    that NaN equals NaN)."""
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items()
                    if not any(word in k for word in ("second", "timing", "realtime", "config"))}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v

    return json.dumps(strip(value), sort_keys=True)


def _model_arrays(library_dir):
    """The saved model's arrays, and its restarts' seeds and bounds (its metadata holds n_jobs and wall times)."""
    with np.load(Path(library_dir) / "model.npz", allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files if name != "__metadata__"}
        meta = json.loads(npz["__metadata__"].tobytes())
    restarts = meta["fitted"]["restarts_"]
    assert len(restarts) >= 2
    arrays["restarts"] = np.array([[r["seed"], r["lower_bound"], r["selection_bound"]] for r in restarts])
    return arrays


def _assert_same_arrays(a, b):
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    out = tmp_path_factory.mktemp("one")
    return _study(out, 1), out


def test_a_study_in_two_local_processes_is_the_study_in_one(one_process, tmp_path):
    report, out = one_process
    assert len(report["restarts"]) == 2 and report["n_templates"] >= 1
    assert all(t["conditioning"]["forward_rollouts_median"] > 0 for t in report["templates"])
    two = _study(tmp_path / "two", 2)
    assert _comparable(two) == _comparable(report)
    _assert_same_arrays(_model_arrays(tmp_path / "two" / "library"), _model_arrays(out / "library"))


def _worker_caches():
    """On a worker: (loaded libraries, built Drake diagrams) that this process holds."""
    from balero.sim import episode
    from balero.study import movements

    return len(movements._WORKER_CACHE), len(episode._RUNNERS)


def test_a_study_on_a_dask_cluster_is_the_study_in_one_process(one_process, cluster, tmp_path):
    report, out = one_process
    with distributed.Client(cluster.scheduler_address) as client, joblib.parallel_config(backend="dask"):
        on_cluster = _study(tmp_path / "dask", 1)  # jobs=1, yet on the cluster: the active backend decides
        caches = client.run(_worker_caches)
    assert _comparable(on_cluster) == _comparable(report)
    _assert_same_arrays(_model_arrays(tmp_path / "dask" / "library"), _model_arrays(out / "library"))
    # the searches and the rollouts ran on the cluster's workers, which loaded the library and built diagrams
    assert sum(n for n, _ in caches.values()) >= 1 and sum(d for _, d in caches.values()) >= 1


# ----------------------------------------------------------------------------------------- the command line
@pytest.fixture(scope="module")
def six(tmp_path_factory):
    from balero import demos

    data = demos.load_default()
    pick = np.concatenate([np.nonzero(data.labels == style)[0][:3] for style in (0, 1)])
    path = tmp_path_factory.mktemp("data") / "six.npz"
    demos.save(data.subset(pick), path)
    return path


def test_learn_on_a_scheduler_saves_the_library_learned_locally(six, cluster, tmp_path, capsys):
    args = ["learn", str(six), "--hidden-dim", "2", "--max-iter", "3", "--components", "2", "3"]
    assert main(args + ["--out", str(tmp_path / "local"), "--jobs", "2"]) == 0
    assert main(args + ["--out", str(tmp_path / "dask"), "--scheduler", cluster.scheduler_address]) == 0
    local, remote = _model_arrays(tmp_path / "local"), _model_arrays(tmp_path / "dask")
    _assert_same_arrays(remote, local)
    assert np.isfinite(local["restarts"]).all() and local["post.m1"].size > 0


def test_an_unreachable_scheduler_is_a_one_line_user_error(tmp_path, capsys, monkeypatch):
    import balero.parallel

    monkeypatch.setattr(balero.parallel, "CONNECT_TIMEOUT", "1s")
    code = main(["learn", "default", "--out", str(tmp_path / "lib"), "--scheduler", "tcp://127.0.0.1:1"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith("balero: error: cannot reach the Dask scheduler at 'tcp://127.0.0.1:1'"), err
    assert not (tmp_path / "lib").exists()


def test_the_scheduler_defaults_to_the_environment(monkeypatch):
    from balero.cli import build_parser

    monkeypatch.setenv("BALERO_SCHEDULER", "tcp://scheduler:8786")
    parser = build_parser()
    for command in (["run"], ["learn", "default", "--out", "x"], ["demos"]):
        assert parser.parse_args(command).scheduler == "tcp://scheduler:8786"
    assert parser.parse_args(["learn", "default", "--out", "x", "--scheduler", "tcp://b:1"]).scheduler == "tcp://b:1"
    monkeypatch.delenv("BALERO_SCHEDULER")
    assert build_parser().parse_args(["run"]).scheduler is None
