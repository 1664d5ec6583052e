"""The heap setting made at import (jaxshade._heap, on by default, JAXSHADE_HEAP=0 turns it
off): a call's freed temporaries are reused by the next call instead of being mapped,
page-faulted and zeroed again."""

import os
import subprocess
import sys

import pytest

from jaxshade import _heap


_PROBE = """
import resource, sys
if sys.argv[1] == "late":
    import jax.numpy as jnp
    jnp.zeros(1).block_until_ready()  # JAX's backends start before jaxshade is imported
import jax, jax.numpy as jnp
import jaxshade
barrier = jax.lax.optimization_barrier  # two temporaries of n float32, each computed in full
f = jax.jit(lambda x: barrier(x * 2.0)[::-1].sum() + barrier(x + 1.0).sum())
out = [jaxshade._heap.STATUS]
for job in sys.argv[2].split(","):  # n:calls, one after another
    x = jnp.ones((int(job.split(":")[0]),))
    faults = []
    for _ in range(int(job.split(":")[1])):
        r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        f(x).block_until_ready()
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)
    late = faults[len(faults) // 3:]  # the calls after the first third
    out.append(str(sum(late) / len(late)))  # a call's, on average
print(" | ".join(out))
"""


def _pages(n: int) -> int:
    """The 4 KiB pages of the probe's two temporaries of n float32: faulted per call
    when they are not kept."""
    return 2 * n * 4 // 4096


PAGES = _pages(1 << 22)


def _probe(env: dict, when: str = "early", jobs=((1 << 22, 48),)) -> tuple[str, ...]:
    """(jaxshade._heap.STATUS, then a call's page faults (float) for each job) in a fresh
    process whose function has two temporaries of n float32 each, called `calls` times
    for each (n, calls) of `jobs` in turn (by default 16 MB, 48 calls)."""
    ours = ("JAXSHADE_HEAP", "GLIBC_TUNABLES", _heap._ASYNC_VAR)
    base = {k: v for k, v in os.environ.items() if k not in ours and not k.startswith("MALLOC_")}
    args = [sys.executable, "-c", _PROBE, when, ",".join(f"{n}:{c}" for n, c in jobs)]
    out = subprocess.run(args, env={**base, **env}, capture_output=True, text=True,
                         timeout=120, check=True)  # fmt: skip
    status, *faults = out.stdout.strip().split(" | ")
    return (status.strip(), *map(float, faults))


BIG = 10 << 20  # two 40 MB temporaries: an 80 MB block (see the thread-heap test)


@pytest.fixture(scope="module")
def by_default():
    """One process as by default: the 16 MB probe (48 calls), then the 80 MB one (20)."""
    return _probe({}, jobs=((1 << 22, 48), (BIG, 20)))


@pytest.mark.skipif(_heap._glibc() is None, reason="the heap setting is glibc's (Linux)")
@pytest.mark.parametrize("env, status", [({}, "set"), ({"JAXSHADE_HEAP": "0"}, "off")])
def test_freed_temporaries_are_reused_by_default(env, status, request):
    # By default a call of a jitted function reuses its temporaries' pages, where glibc's
    # own defaults map them afresh every call (every page, every call). Not on every call
    # at first: a small allocation can split the hole a call freed, and the next call's
    # block then lands past it and grows the heap once more, until the heap has holes
    # enough. On the 2-core machine, in 20 processes of this probe (measured with the
    # setting's earlier one-arena form), 4 to 9 of the 48 calls faulted their block in,
    # the last of them anywhere from the 6th call to the 48th; calls 16-47 faulted in 0
    # to 5 of 32. So this averages calls 16-47 (the probe's last two thirds).
    got_status, faults = request.getfixturevalue("by_default")[:2] if not env else _probe(env)
    assert got_status.startswith(status)
    if status == "set":
        assert faults < 0.4 * PAGES
    else:
        assert faults > 0.9 * PAGES


@pytest.mark.skipif(_heap._glibc() is None, reason="the heap setting is glibc's (Linux)")
def test_a_late_import_says_the_setting_is_partial():
    assert _probe({}, "late", jobs=((1024, 1),))[0].startswith("partial")  # its status only


@pytest.mark.skipif(_heap._glibc() is None, reason="the heap setting is glibc's (Linux)")
def test_a_block_over_a_thread_heap_is_kept_by_the_synchronous_dispatch(by_default):
    # Two 40 MB temporaries: an 80 MB block, over the 64 MB a thread arena's heap holds.
    # Run in the calling thread (the setting's synchronous dispatch), the main heap keeps
    # it; run on one of XLA's threads (JAX's asynchronous dispatch, which a user's own
    # JAX_CPU_ENABLE_ASYNC_DISPATCH=1 keeps, and says so), glibc maps it afresh every
    # call even without `mmap` allowed. 20 calls (after the 16 MB probe's, in the same
    # process): such a block settled by the 7th in 4 processes of 4.
    pages = _pages(BIG)
    status, _, faults = by_default
    assert status == "set" and faults < 0.4 * pages
    status, faults = _probe({_heap._ASYNC_VAR: "1"}, jobs=((BIG, 20),))
    assert status.startswith("partial") and _heap._ASYNC_VAR in status
    assert faults > 0.9 * pages


def _defaults(monkeypatch, glibc) -> None:
    """An in-process `_heap.apply()` as by default (no JAXSHADE_HEAP, no malloc options
    of the user's own), with `glibc` standing in for `_heap._glibc`; `STATUS` is
    restored after the test."""
    monkeypatch.setattr(_heap, "STATUS", _heap.STATUS)
    monkeypatch.setattr(_heap, "_glibc", glibc)
    monkeypatch.delenv("JAXSHADE_HEAP", raising=False)
    monkeypatch.delenv("GLIBC_TUNABLES", raising=False)
    for k in [k for k in os.environ if k.startswith("MALLOC_")]:
        monkeypatch.delenv(k)


def test_jax_s_own_dispatch_variable_is_read_as_jax_reads_it(monkeypatch):
    _defaults(monkeypatch, lambda: lambda option, value: 1)  # a mallopt that accepts
    for value, status in (("1", "partial"), ("True", "partial"), ("false", "set"), ("0", "set")):
        monkeypatch.setenv(_heap._ASYNC_VAR, value)
        # set: this process's backends started long ago, so "partial" would say so
        got = _heap.apply()
        assert got.startswith(status) or (status == "set" and "backends" in got), (value, got)
        assert (_heap._ASYNC_VAR in got) == (status == "partial"), (value, got)


def test_malloc_options_of_the_users_own_are_kept(monkeypatch):
    # Checked before any mallopt call: nothing of the user's choice is overridden.
    _defaults(monkeypatch, lambda: pytest.fail("mallopt must not be called"))
    for env in ({"GLIBC_TUNABLES": "glibc.malloc.arena_max=2"}, {"MALLOC_ARENA_MAX": "2"}):
        with monkeypatch.context() as m:
            for k, v in env.items():
                m.setenv(k, v)
            assert _heap.apply().startswith("kept")


def test_without_glibc_nothing_is_called(monkeypatch):
    _defaults(monkeypatch, lambda: None)
    assert _heap.apply().startswith("unavailable")
