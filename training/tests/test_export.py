"""The export recipe of weights_format/: files it writes pass its manifest checks, load in
the Rust engine, and give the numpy reference's output; bad inputs are named."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from safetensors.numpy import load_file, safe_open

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "weights_format"))
sys.path.insert(0, os.path.join(ROOT, "training"))

from export_pose import ExportError, feature_length, swap_spatial_order, write_pose_file  # noqa: E402
from deepavo_train.reference_numpy import forward, write_flo  # noqa: E402

H, W = 64, 128


def random_tensors(attention="cbam", seed=0):
    rng = np.random.default_rng(seed)
    t = {}
    for q in range(4):
        for s, (o, i, k, r) in enumerate([(64, 2, 9, 4), (20, 64, 3, 1)], start=1):
            t[f"branch{q}.conv{s}.weight"] = rng.normal(0, np.sqrt(2 / (i * k * k)), (o, i, k, k))
            t[f"branch{q}.conv{s}.bias"] = rng.normal(0, 0.05, o)
            if attention != "none":
                a = f"branch{q}.att{s}.channel"
                t[f"{a}.fc1.weight"] = rng.normal(0, 0.3, (r, o))
                t[f"{a}.fc1.bias"] = np.zeros(r)
                t[f"{a}.fc2.weight"] = rng.normal(0, 0.3, (o, r))
                t[f"{a}.fc2.bias"] = np.zeros(o)
            if attention == "cbam":
                t[f"branch{q}.att{s}.spatial.conv.weight"] = rng.normal(0, 0.1, (1, 2, 7, 7))
    n = feature_length(H, W)
    t["head.fc0.weight"] = rng.normal(0, np.sqrt(2 / n), (16, n))
    t["head.fc0.bias"] = np.zeros(16)
    t["head.fc1.weight"] = rng.normal(0, 0.25, (2, 16))
    t["head.fc1.bias"] = np.zeros(2)
    return t


def test_feature_length_matches_the_paper():
    assert feature_length(370, 1226) == 37280
    assert feature_length(64, 128) == 1696


@pytest.mark.parametrize("attention", ["cbam", "se", "none"])
def test_written_file_has_the_metadata_and_tensors(tmp_path, attention):
    t = random_tensors(attention)
    path = str(tmp_path / "m.safetensors")
    write_pose_file(t, path, H, W, attention=attention, dtype="f16", metadata={"provenance": "test"})
    with safe_open(path, "np") as f:
        meta = f.metadata()
    assert meta["format"] == "deepavo-pose" and meta["attention"] == attention and meta["output"] == "planar"
    assert meta["input_height"] == str(H) and meta["provenance"] == "test"
    loaded = load_file(path)
    assert set(loaded) == set(t) and all(v.dtype == np.float16 for v in loaded.values())


def test_official_cbam_order_swaps_the_spatial_inputs():
    t = random_tensors("cbam")
    swapped = swap_spatial_order(t)
    w = t["branch0.att1.spatial.conv.weight"]
    assert np.array_equal(swapped["branch0.att1.spatial.conv.weight"][:, 0], w[:, 1])
    assert np.array_equal(swapped["branch0.conv1.weight"], t["branch0.conv1.weight"])


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda t: t.pop("branch1.conv2.weight"), "missing tensor 'branch1.conv2.weight'"),
        (lambda t: t.update({"branch0.extra": np.zeros(3)}), "unexpected tensor 'branch0.extra'"),
        (lambda t: t.update({"branch2.conv1.weight": np.zeros((64, 2, 7, 7))}), "branch2.conv1.weight"),
        (lambda t: t.update({"head.fc0.weight": np.zeros((16, 100))}), "head.fc0.weight"),
    ],
)
def test_bad_tensors_are_named(tmp_path, mutate, message):
    t = random_tensors("cbam")
    mutate(t)
    with pytest.raises(ExportError, match=message.replace("(", r"\(").replace(")", r"\)")):
        write_pose_file(t, str(tmp_path / "bad.safetensors"), H, W)
    assert not (tmp_path / "bad.safetensors").exists()


def deepavo_binary():
    path = os.path.join(ROOT, "target", "release", "deepavo")
    assert os.path.exists(path), "build the engine first: cargo build --release"
    return path


@pytest.mark.parametrize("attention", ["cbam", "none"])
def test_the_rust_engine_agrees_with_the_numpy_reference(tmp_path, attention):
    t = random_tensors(attention, seed=3)
    path = str(tmp_path / "m.safetensors")
    write_pose_file(t, path, H, W, attention=attention)
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    flow = np.stack([(xs - 60) * 0.05 + 1.0, (ys - 30) * 0.05]).astype(np.float32)
    write_flo(str(tmp_path / "f.flo"), flow)
    meta = {"attention": attention, "input_height": H, "input_width": W}
    f32 = {k: np.asarray(v, np.float32).astype(np.float64) for k, v in t.items()}
    want = forward(f32, meta, flow.astype(np.float64))
    out = subprocess.run(
        [deepavo_binary(), "pose", "--weights", path, "--flow", str(tmp_path / "f.flo"), "--json", "--backend", "cpu"],
        capture_output=True, text=True, check=True,
    )
    got = json.loads(out.stdout)
    np.testing.assert_allclose([got["delta_p_m"], got["delta_phi_rad"]], want, rtol=1e-4, atol=1e-6)


def test_fine_tuning_init_undoes_the_folded_normalisation(tmp_path):
    """export folds input scale and target statistics in; --init's unfold takes them out."""
    import jax

    from deepavo_train import export, model

    params, state = model.init_params(jax.random.PRNGKey(3), H, W, "cbam", (16,))
    rng = np.random.default_rng(4)
    params = {k: v + rng.normal(0, 0.05, v.shape).astype(np.float32) for k, v in params.items()}
    state = {k: v + np.abs(rng.normal(0, 0.1, v.shape)).astype(np.float32) for k, v in state.items()}
    scale, mean, std = 7.5, np.array([1.2, 0.0]), np.array([0.9, 0.011])
    path = str(tmp_path / "m.safetensors")
    export.export(path, params, state, H, W, "cbam", scale, mean, std, dtype="f32")
    folded = load_file(path)
    assert not np.allclose(folded["head.fc1.bias"], params["head.fc1.bias"], atol=1e-3), "nothing was folded"
    back_p, back_s = export.unfold_normalisation(path, params, state, scale, mean, std)
    for k in params:
        np.testing.assert_allclose(back_p[k], params[k], rtol=1e-5, atol=1e-6, err_msg=k)
    for k in state:
        np.testing.assert_allclose(back_s[k], state[k], rtol=1e-5, atol=1e-6, err_msg=k)
    other, _ = model.init_params(jax.random.PRNGKey(3), H, W, "none", (16,))
    with pytest.raises(SystemExit, match="does not match"):
        export.unfold_normalisation(path, other, state, scale, mean, std)
