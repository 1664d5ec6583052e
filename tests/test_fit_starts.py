"""`fit(..., starts=N)`: N start points scored in one batched render, sharded over the
devices, the fit going on from the best (`fit._starts`).

The sharded run is a subprocess (tests/starts_worker.py) with 4 forced host devices,
as tests/test_shard.py does; it fits, with 16 starts (the integers drawn too:
`fit._starts.KEEP_INTEGERS = False`), the cel case that one start leaves in the 12-band
minimum (tests/test_fit_success.py, integer retries off).
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from jaxshade.fit import _params, _starts  # pyright: ignore[reportMissingImports]
from test_shard import _env  # the 4-device environment of tests/test_shard.py

from jaxshade import effects, fit


WORKER = os.path.join(os.path.dirname(__file__), "starts_worker.py")


@pytest.fixture(scope="module")
def four_devices(tmp_path_factory):
    out = tmp_path_factory.mktemp("starts") / "out.json"
    proc = subprocess.run([sys.executable, WORKER, str(out)], env=_env(4), capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(out.read_text())


def test_sixteen_starts_recover_from_the_minimum_one_start_falls_into(four_devices):
    # One start: test_fit_success.py::test_a_fit_stuck_in_a_wrong_band_count_is_not_a_success
    many = four_devices["many"]
    assert four_devices["devices"] == [0, 1, 2, 3]
    assert many["success"], many["status"]
    assert many["levels"] == 4 and many["light_error"] < 1.0, many
    assert abs(many["thickness"] / 0.0539 - 1) < 0.02, many
    losses = many["start_losses"]
    assert len(losses) == 16 and many["start_index"] == int(np.argmin(losses)) != 0
    assert many["renders"] > 16  # the 16 scores count as renders


def test_the_starts_are_scored_sharded_and_equal_one_device(four_devices):
    many, single = four_devices["many"], four_devices["single"]
    # One batch of 16 points (k = 5: thickness, light, levels), each device holding its 4.
    assert four_devices["shards"] == [[[d, [4, 5]] for d in range(4)]], four_devices["shards"]
    np.testing.assert_allclose(many["start_losses"], single["start_losses"], rtol=1e-6)
    assert single["status"].startswith("stopped by the callback at step 0")


def test_drawn_starts_lie_inside_their_bounds_and_repeat_with_the_seed():
    starts = {"a": np.array([0.3, 0.7]), "b": np.array([0.05]), "c": np.array([1.0, -1.0, 0.0])}
    bounds = {"a": (0.0, 1.0), "b": (0.0, np.inf), "c": (-np.inf, np.inf)}
    packing, tf, z0 = _params.pack(starts, bounds)
    zs = _starts.draw(packing, tf, z0, 200)
    np.testing.assert_array_equal(zs[0], z0)  # the given start first
    np.testing.assert_array_equal(zs, _starts.draw(packing, tf, z0, 200))
    x = np.stack([np.concatenate([np.asarray(v) for v in packing.from_z(z, tf).values()])
                  for z in zs])  # fmt: skip
    a, b, c = x[:, :2], x[:, 2], x[:, 3:]
    assert np.all((a > 0) & (a < 1)) and np.all(b > 0)
    # Uniform in both bounds: each decile of [0, 1] holds some of the 199 draws.
    assert len(np.unique(np.floor(a[1:] * 10))) == 10
    # A free vector spreads by its largest magnitude (1), its 0 component too.
    assert 0.4 < np.std(c[1:, 2]) < 1.0 and np.all(np.std(c[1:], axis=0) > 0.4)
    # Frozen components keep their start.
    frozen = _starts.draw(packing, tf.freeze(slice(2, 3), 0.05), z0, 5)
    np.testing.assert_array_equal(frozen[:, 2], z0[2])


def test_starts_is_checked():
    with pytest.raises(ValueError, match="`starts` must be an integer >= 1"):
        fit.fit(effects.get("cel-shading"), None, starts=0)
