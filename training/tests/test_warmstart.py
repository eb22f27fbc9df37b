"""The least-squares warm start (`train.py --warm-start linear`): the network it builds must
compute the regression, so targets that are exactly linear in box-averaged flow cells must
come out (almost) exactly, for every attention variant."""

import json
import os
import sys

import numpy as np
import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "training"))

from deepavo_train import model, train  # noqa: E402
from deepavo_train.reference_numpy import avg_pool, conv2d  # noqa: E402
from safetensors.numpy import safe_open  # noqa: E402

H, W = 50, 90  # odd quadrant sizes
N_GAP = sum(2 * g["gap"][0] * g["gap"][1] for g in model.geometry(H, W))


def box_cells(pooled):
    """Independent numpy: per quadrant, u and v box-filtered (3x3, stride 2) and avg-pooled 4x4."""
    out = []
    box = np.ones((1, 1, 3, 3)) / 9.0
    for g in model.geometry(H, W):
        gh, gw = g["gap"]
        q = pooled[g["offset"]:g["offset"] + 2 * gh * gw].reshape(2, gh, gw).astype(np.float64)
        for c in range(2):
            out.append(avg_pool(conv2d(q[c:c + 1], box, None, 2, 1), 4, 4, 2).reshape(-1))
    return np.concatenate(out)


def write_sequence(folder, name, pooled, targets):
    np.save(folder / f"{name}.quadrants.npy", pooled.astype(np.float32))
    np.save(folder / f"{name}.targets.npy", targets)
    meta = {"flow": "test", "gap_len": pooled.shape[1], "has_targets": True, "input_height": H, "input_width": W,
            "pairs": len(pooled), "sequence": name, "stride": 1}
    (folder / f"{name}.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("attention", ["cbam", "se", "none"])
def test_linear_warm_start_recovers_a_linear_target(tmp_path, attention):
    rng = np.random.default_rng(3)
    pooled = {s: rng.normal(0, 3, (n, N_GAP)) for s, n in (("00", 900), ("01", 300))}
    cells = {s: np.stack([box_cells(p) for p in pooled[s]]) for s in pooled}
    coef = rng.normal(0, 1, (cells["00"].shape[1], 2)) * [0.02, 0.0005]
    for s in pooled:
        y = cells[s] @ coef + [1.2, 0.0]
        write_sequence(tmp_path, s, pooled[s], y)
    out = tmp_path / "ws.safetensors"
    result = train.main(["--data", str(tmp_path), "--train", "00", "--val", "01", "--out", str(out), "--epochs", "0",
                         "--warm-start", "linear", "--attention", attention, "--hidden", "32,16", "--dtype", "f32"])
    y_va = cells["01"] @ coef + [1.2, 0.0]
    pred, _ = model.forward(result["params"], result["state"], pooled["01"].astype(np.float32) / result["input_scale"],
                            H, W, attention)
    pred = np.asarray(pred, np.float64) * result["t_std"] + result["t_mean"]
    rel = np.sqrt(np.mean((pred - y_va) ** 2, axis=0)) / y_va.std(axis=0)
    assert (rel < 0.02).all(), f"warm start misses a linear target: relative rms {rel}"
    with safe_open(str(out), "np") as f:
        meta = f.metadata()
    assert meta["warm_start"] == "linear" and meta["best_epoch"] == "0"


def test_warm_start_and_init_are_exclusive(tmp_path):
    with pytest.raises(SystemExit, match="--warm-start"):
        train.main(["--data", str(tmp_path), "--train", "00", "--val", "01", "--out", str(tmp_path / "m.safetensors"),
                    "--warm-start", "linear", "--init", str(tmp_path / "none.safetensors")])


def test_frozen_batch_norm_trains_on_the_running_statistics():
    import jax

    params, state = model.init_params(jax.random.PRNGKey(0), H, W, "cbam", (16,))
    state = {k: v + 0.5 for k, v in state.items()}  # running statistics unlike any batch's
    x = np.random.default_rng(1).normal(0, 1, (6, N_GAP)).astype(np.float32)
    frozen, new = model.forward(params, state, x, H, W, "cbam", train=True, batch_stats=False)
    evaluated, _ = model.forward(params, state, x, H, W, "cbam")
    batch, moved = model.forward(params, state, x, H, W, "cbam", train=True)
    assert new == {} and moved != {}
    np.testing.assert_allclose(frozen, evaluated, rtol=1e-6)
    assert not np.allclose(batch, evaluated, rtol=1e-3)
