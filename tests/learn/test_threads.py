"""The learner's thread helper: every item once, in its thread's own scratch space, BLAS single-threaded."""

import threading

import pytest

from balero.learn import threads


def test_every_item_runs_once_with_its_threads_scratch_space():
    seen, lock = [], threading.Lock()
    workspace = {"t0": {"name": "a"}, "t1": {"name": "b"}, "name": "main"}

    def work(i, space):
        with lock:
            seen.append((i, space["name"]))

    threads.run_interleaved(work, 7, 2, workspace, "t")
    assert sorted(i for i, _ in seen) == list(range(7))
    assert all(name == "ab"[i % 2] for i, name in seen)  # thread j takes items j, j + 2, ...
    seen.clear()
    threads.run_interleaved(work, 3, 1, workspace, "t")
    assert seen == [(0, "main"), (1, "main"), (2, "main")]  # one thread: in order, here, in the workspace
    fresh = {}
    threads.run_interleaved(lambda i, space: space.setdefault("items", []).append(i), 4, 2, fresh, "t")
    assert fresh == {"t0": {"items": [0, 2]}, "t1": {"items": [1, 3]}}  # per-thread spaces kept in the workspace


def test_blas_is_held_to_one_thread_while_our_threads_run():
    import threadpoolctl  # always installed: scikit-learn, a dependency of balero, requires it

    inside = []
    threads.run_interleaved(
        lambda i, _: inside.append(max(p["num_threads"] for p in threadpoolctl.threadpool_info()
                                       if p["user_api"] == "blas")), 2, 2, None, "t")
    assert inside == [1, 1]


def test_errors_in_a_thread_propagate():
    def work(i, _):
        if i == 3:
            raise ValueError("item 3 failed")

    with pytest.raises(ValueError, match="item 3 failed"):
        threads.run_interleaved(work, 4, 2, None, "t")
