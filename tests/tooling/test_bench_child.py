"""bench/common.run_in_child: the spawned child's result, error and timeout statuses
(the benchmarks run each configuration in a fresh process through it)."""
import time

from mi_shprod.bench import common


def _ok(value, q):
    q.put(("phase", "work"))
    q.put(("result", value * 2))


def _fails(value, q):
    q.put(("phase", "work"))
    q.put(("error", f"ValueError: bad {value}\ntraceback..."))


def _hangs(value, q):
    q.put(("phase", "first frame"))
    time.sleep(60)


def test_result_error_and_timeout():
    run = common.run_in_child(_ok, (21,), lambda where, since, t0: (t0 + 60, "--run-timeout-s"))
    assert run.result == 42 and run.err is None
    run = common.run_in_child(_fails, (7,), lambda where, since, t0: (t0 + 60, "--run-timeout-s"))
    assert run.result is None and run.status({}) == "error: ValueError: bad 7"

    def deadline(where, since, t0):      # a shorter limit once the first frame started
        return (since + 1.0, "--first-timeout-s") if where == "first frame" else (t0 + 60, "--run-timeout-s")
    t = time.perf_counter()
    run = common.run_in_child(_hangs, (0,), deadline)
    assert time.perf_counter() - t < 30
    assert run.result is None
    assert run.status({"--first-timeout-s": 1.0}) == "timeout: killed after --first-timeout-s 1 s in the first frame"
