"""numba's thread count: the CPUs the process may use (affinity, cgroup quota), or the setting."""

import os

import numba
import pytest

import hevoc
from hevoc import _threads


def test_available_cpus_follow_affinity_and_the_cgroup_quota(tmp_path, monkeypatch):
    affinity = len(os.sched_getaffinity(0))
    monkeypatch.setattr(_threads, "_CPU_MAX", tmp_path / "absent")
    assert _threads.available_cpus() == affinity
    quota = tmp_path / "cpu.max"
    monkeypatch.setattr(_threads, "_CPU_MAX", quota)
    quota.write_text("max 100000\n")
    assert _threads.available_cpus() == affinity
    quota.write_text("50000 100000\n")  # half a CPU: one thread
    assert _threads.available_cpus() == 1
    quota.write_text(f"{150000 * affinity} 100000\n")  # more than the affinity allows: the affinity
    assert _threads.available_cpus() == affinity
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})  # pinned to one CPU (taskset)
    assert _threads.available_cpus() == 1


def test_kernel_threads_setting_then_environment_then_cpus(monkeypatch):
    monkeypatch.delenv("HEVOC_THREADS", raising=False)
    assert _threads.kernel_threads() == min(_threads.available_cpus(), numba.config.NUMBA_NUM_THREADS)
    monkeypatch.setenv("HEVOC_THREADS", "1")
    assert _threads.kernel_threads() == 1
    monkeypatch.setenv("HEVOC_THREADS", "999")
    assert _threads.kernel_threads() == numba.config.NUMBA_NUM_THREADS  # never more than numba's pool
    with hevoc.settings.override(threads=1):
        assert _threads.kernel_threads() == 1  # the setting wins over the environment
    monkeypatch.setenv("HEVOC_THREADS", "two")
    with pytest.raises(hevoc.ParameterError, match="HEVOC_THREADS must be an integer >= 1.*'two'"):
        _threads.kernel_threads()
    with hevoc.settings.override(threads=0), pytest.raises(hevoc.ParameterError, match="settings.threads.*got 0"):
        _threads.kernel_threads()


def test_kernel_threads_block_sets_and_restores_numba(monkeypatch):
    monkeypatch.delenv("HEVOC_THREADS", raising=False)
    before = numba.get_num_threads()
    with hevoc.settings.override(threads=1), _threads.kernel_threads_block():
        assert numba.get_num_threads() == 1
    assert numba.get_num_threads() == before


def test_import_sets_a_passive_openmp_wait_unless_the_user_chose(monkeypatch):
    import subprocess
    import sys

    code = "import os, hevoc; print(os.environ.get('OMP_WAIT_POLICY'))"
    base = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    base["PYTHONPATH"] = os.pathsep.join(sys.path)

    def run(**extra):
        return subprocess.run([sys.executable, "-c", code], env={**base, **extra}, check=True,
                              capture_output=True, text=True).stdout.strip()

    assert run() == "PASSIVE"
    assert run(OMP_WAIT_POLICY="ACTIVE") == "ACTIVE"
    assert run(GOMP_SPINCOUNT="300000") == "None"  # the user's spin count: libgomp's own policy
