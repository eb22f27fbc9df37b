"""Smoke test of the trainer on a tiny synthetic dataset made by the engine itself
(`deepavo synth` -> `deepavo features`), one epoch, export, reload; and the parity of an
exported file across the JAX model, the Rust CPU reference and the Rust GPU path."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "training"))

from deepavo_train import data, model, train  # noqa: E402
from deepavo_train.reference_numpy import avg_pool, quadrants, write_flo  # noqa: E402
from safetensors.numpy import load_file, safe_open  # noqa: E402

H, W = 64, 192


def deepavo(*args):
    exe = os.path.join(ROOT, "target", "release", "deepavo")
    assert os.path.exists(exe), "build the engine first: cargo build --release"
    env = dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))
    return subprocess.run([exe, *args], capture_output=True, text=True, check=True, env=env).stdout


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    deepavo("synth", "--out", str(root / "kitti"), "--sequences", "2", "--frames", "12", "--seed", "77",
            "--width", "384", "--height", "128")
    seqs = [str(root / "kitti" / "sequences" / s) for s in ("00", "01")]
    deepavo("features", *seqs, "--out", str(root / "features"), "--size", f"{W}x{H}")
    return root / "features"


def test_one_epoch_trains_exports_and_reloads(dataset, tmp_path):
    out = tmp_path / "m.safetensors"
    result = train.main(["--data", str(dataset), "--train", "00", "--val", "01", "--out", str(out),
                         "--epochs", "1", "--batch", "4", "--hidden", "16"])
    assert len(result["history"]) == 1 and np.isfinite(result["val_loss"])
    with safe_open(str(out), "np") as f:
        meta = f.metadata()
    for key in ("train_sequences", "flow", "epochs", "alpha", "train_loss", "val_loss"):
        assert key in meta, key
    assert meta["flow"].startswith("dis ")
    info = deepavo("weights", "info", str(out))
    assert "attention:   cbam" in info and f"{W}x{H}" in info


@pytest.mark.parametrize("attention,warm", [("cbam", "none"), ("none", "none"), ("cbam", "linear")])
def test_exported_file_agrees_across_jax_rust_cpu_and_gpu(dataset, tmp_path, attention, warm):
    out = tmp_path / f"{attention}.safetensors"
    train.main(["--data", str(dataset), "--train", "00", "--val", "01", "--out", str(out), "--epochs", "1",
                "--batch", "4", "--hidden", "16", "--attention", attention, "--dtype", "f32", "--warm-start", warm])
    # The exported (normalisation-folded) file, run by the JAX model with identity scaling.
    t = load_file(str(out))
    params = {k: v for k, v in t.items() if "running_" not in k}
    state = {k: v for k, v in t.items() if "running_" in k}
    rng = np.random.default_rng(5)
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    flow = np.stack([(xs - W / 2) * 0.04 + rng.normal(0, 0.3, (H, W)), (ys - H / 2) * 0.04]).astype(np.float32)
    write_flo(str(tmp_path / "f.flo"), flow)
    pooled = np.concatenate([avg_pool(q.astype(np.float64), 4, 4, 2).reshape(-1) for q in quadrants(flow)])
    pred, _ = model.forward(params, state, pooled[None].astype(np.float32), H, W, attention)
    want = np.asarray(pred[0], np.float64)
    for backend in ("cpu", "gpu"):
        got = json.loads(deepavo("pose", "--weights", str(out), "--flow", str(tmp_path / "f.flo"), "--json",
                                 "--backend", backend))
        np.testing.assert_allclose([got["delta_p_m"], got["delta_phi_rad"]], want, rtol=1e-4, atol=1e-6,
                                   err_msg=f"Rust {backend} vs JAX ({attention})")


def test_evaluate_on_features_matches_deepavo_run(dataset, tmp_path):
    """The fast trajectory check (JAX on the exported quadrants) gives the trajectory of the
    full engine pipeline (`deepavo run`: images -> flow -> pose network -> integration)."""
    from deepavo_train import evaluate

    weights = tmp_path / "m.safetensors"
    train.main(["--data", str(dataset), "--train", "00", "--val", "01", "--out", str(weights), "--epochs", "1",
                "--batch", "4", "--hidden", "16", "--dtype", "f32"])
    kitti = dataset.parent / "kitti"
    run_out = tmp_path / "run" / "01.txt"
    deepavo("run", str(kitti / "sequences" / "01"), "--weights", str(weights), "--out", str(run_out), "--quiet",
            "--backend", "cpu")
    exe = os.path.join(ROOT, "target", "release", "deepavo")
    rc = evaluate.main(["--weights", str(weights), "--data", str(dataset), "--sequences", "01",
                        "--gt-dir", str(kitti / "poses"), "--out", str(tmp_path / "fast"), "--deepavo", exe])
    assert rc == 0
    want, got = np.loadtxt(run_out), np.loadtxt(tmp_path / "fast" / "01.txt")
    assert want.shape == got.shape == (12, 12)
    assert np.abs(want[-1, [3, 11]]).max() > 0.1, "the trajectory must move for the comparison to mean anything"
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_weight_averaging_trains_and_records_itself(dataset, tmp_path):
    out = tmp_path / "ema.safetensors"
    result = train.main(["--data", str(dataset), "--train", "00", "--val", "01", "--out", str(out), "--epochs", "2",
                         "--batch", "4", "--hidden", "16", "--ema", "0.9", "--mirror"])
    assert len(result["history"]) == 2 and np.isfinite(result["val_loss"])
    # The reported validation loss is the exported (averaged) weights' with their statistics.
    x_va, y_va, _, _, _ = data.load_sequences(str(dataset), ["01"])
    pred, _ = model.forward(result["params"], result["state"], x_va / result["input_scale"], H, W, "cbam")
    pred = np.asarray(pred, np.float64) * result["t_std"] + result["t_mean"]
    err = (pred - y_va) ** 2
    np.testing.assert_allclose(np.mean(err[:, 0] + 100.0 * err[:, 1]), result["val_loss"], rtol=1e-4)
    with pytest.raises(SystemExit, match="--ema"):
        train.main(["--data", str(dataset), "--train", "00", "--val", "01", "--out", str(out), "--ema", "1"])
    with safe_open(str(out), "np") as f:
        meta = f.metadata()
    assert meta["ema"] == "0.9" and meta["mirror"] == "True"


def test_window_starts_stay_inside_one_sequence():
    np.testing.assert_array_equal(data.window_starts([5, 3, 1], 3), [0, 1, 2, 5])
    np.testing.assert_array_equal(data.window_starts([5, 3, 1], 2, step=2), [0, 2, 5])
    np.testing.assert_array_equal(data.window_starts([4], 1), np.arange(4))


def test_window_loss_trains_and_reports_the_windowed_validation_loss(dataset, tmp_path):
    out = tmp_path / "win.safetensors"
    k = 2
    result = train.main(["--data", str(dataset), "--train", "00", "--val", "01", "--out", str(out), "--epochs", "1",
                         "--batch", "4", "--hidden", "16", "--window", str(k), "--alpha", "1000"])
    assert np.isfinite(result["val_loss"])
    # Validation = non-overlapping windows of 01 (11 pairs -> 5 windows), loss k x (mean error)^2 per window.
    x_va, y_va, _, _, lengths = data.load_sequences(str(dataset), ["01"])
    assert lengths == [11]
    pred, _ = model.forward(result["params"], result["state"], x_va[:10] / result["input_scale"], H, W, "cbam")
    pred = np.asarray(pred, np.float64) * result["t_std"] + result["t_mean"]
    mean_err = (pred - y_va[:10]).reshape(5, k, 2).mean(axis=1)
    want = np.mean(k * mean_err[:, 0] ** 2 + 1000.0 * k * mean_err[:, 1] ** 2)
    np.testing.assert_allclose(want, result["val_loss"], rtol=1e-4)
    with safe_open(str(out), "np") as f:
        assert f.metadata()["window"] == "2"
    for bad in ("3", "0"):
        with pytest.raises(SystemExit, match="--window"):
            train.main(["--data", str(dataset), "--train", "00", "--val", "01", "--out", str(out), "--batch", "4",
                        "--window", bad])
    with pytest.raises(SystemExit, match="no training sequence has 12 consecutive pairs"):
        train.main(["--data", str(dataset), "--train", "00", "--val", "01", "--out", str(out), "--batch", "12",
                    "--window", "12"])
