"""The PWC-Net converter of weights_format/: renaming `module` -> `net`, the key-set and
shape checks against the manifest, and the file it writes; numpy arrays stand in for the
torch state_dict (no torch needed)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from safetensors.numpy import load_file, safe_open

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "weights_format"))

import convert_pwc  # noqa: E402
from convert_pwc import ConvertError, check, convert, manifest, rename, rename_key, write  # noqa: E402

KEYS_TXT = os.path.join(ROOT, "..", "shared", "reference", "pwcnet_keys.txt")


def official_state(seed=0):
    """A state_dict with the public file's names (`module...`) and shapes."""
    rng = np.random.default_rng(seed)
    state = {}
    for name, shape in manifest():
        old = name.replace("net", "module")
        state[old] = rng.normal(0.0, 0.05, shape).astype(np.float32)
    return state


def test_importing_the_converter_does_not_need_torch():
    code = f"import sys; sys.path.insert(0, {os.path.join(ROOT, 'weights_format')!r}); import convert_pwc; " \
           "assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_manifest_is_the_official_layout():
    m = manifest()
    assert len(m) == 126
    assert sum(int(np.prod(s)) for _, s in m) == 9_374_274
    assert m[0] == ("netExtractor.netOne.0.weight", (16, 3, 3, 3))
    assert dict(m)["netFiv.netUpfeat.weight"] == (529, 2, 4, 4)
    assert "netSix.netUpflow.weight" not in dict(m)
    with open(convert_pwc.MANIFEST) as f:
        raw = json.load(f)
    assert raw["format"] == "deepavo-pwcnet" and raw["tensor_count"] == 126
    if os.path.exists(KEYS_TXT):  # the reference list the manifest was generated from
        with open(KEYS_TXT) as f:
            ref = [(line.split(" ", 1)[0], tuple(json.loads(line.split(" ", 1)[1]))) for line in f if line.strip()]
        assert ref == m


@pytest.mark.parametrize("key,new", [
    ("moduleExtractor.moduleOne.0.weight", "netExtractor.netOne.0.weight"),
    ("moduleSix.moduleUpflow.bias", "netSix.netUpflow.bias"),
    ("moduleRefiner.moduleMain.12.bias", "netRefiner.netMain.12.bias"),
    ("netTwo.netSix.0.weight", "netTwo.netSix.0.weight"),
    ("module.moduleTwo.moduleOne.0.bias", "netTwo.netOne.0.bias"),  # DataParallel prefix
])
def test_rename_key(key, new):
    assert rename_key(key) == new


def test_rename_rejects_collisions():
    with pytest.raises(ConvertError, match="netTwo.netOne.0.bias"):
        rename({"moduleTwo.moduleOne.0.bias": np.zeros(128), "netTwo.netOne.0.bias": np.zeros(128)})


def test_convert_gives_the_manifest_names_in_order():
    state = official_state()
    out = convert(state)
    assert list(out) == [n for n, _ in manifest()]
    for name, shape in manifest():
        assert out[name].shape == shape and out[name].dtype == np.float32
    np.testing.assert_array_equal(out["netFou.netUpfeat.weight"], state["moduleFou.moduleUpfeat.weight"])


@pytest.mark.parametrize("dtype,np_dtype", [("f32", np.float32), ("f16", np.float16)])
def test_written_file_loads_with_metadata(tmp_path, dtype, np_dtype):
    state = official_state(1)
    path = str(tmp_path / "pwc.safetensors")
    write(state, path, dtype, {"source": "network-default.pytorch"})
    with safe_open(path, "np") as f:
        meta = f.metadata()
    assert meta["format"] == "deepavo-pwcnet" and meta["format_version"] == "1"
    assert meta["source"] == "network-default.pytorch"
    loaded = load_file(path)
    assert len(loaded) == 126
    for old, value in state.items():
        got = loaded[rename_key(old)]
        assert got.dtype == np_dtype and got.shape == value.shape
        np.testing.assert_allclose(got.astype(np.float32), value, rtol=1e-3 if dtype == "f16" else 0, atol=1e-4 if dtype == "f16" else 0)
    assert not os.path.exists(path + ".tmp")


def test_missing_tensor_is_named():
    state = official_state()
    del state["moduleThr.moduleUpfeat.bias"]
    with pytest.raises(ConvertError, match=r"missing tensor 'netThr.netUpfeat.bias' \(1 of 126\)"):
        convert(state)


def test_extra_tensor_is_named():
    state = official_state()
    state["moduleSix.moduleUpflow.weight"] = np.zeros((2, 2, 4, 4), np.float32)
    with pytest.raises(ConvertError, match="unexpected tensor 'netSix.netUpflow.weight'"):
        convert(state)


def test_misshaped_tensor_is_named():
    state = official_state()
    state["moduleFiv.moduleUpfeat.weight"] = np.zeros((2, 529, 4, 4), np.float32)
    with pytest.raises(ConvertError, match=r"'netFiv.netUpfeat.weight': shape \[2, 529, 4, 4\], expected \[529, 2, 4, 4\]"):
        convert(state)


def test_non_finite_tensor_is_named():
    state = official_state()
    state["moduleRefiner.moduleMain.0.weight"][0, 0, 0, 0] = np.nan
    with pytest.raises(ConvertError, match="'netRefiner.netMain.0.weight': non-finite"):
        convert(state)


def test_every_problem_is_reported_at_once():
    tensors = rename(official_state())
    del tensors["netTwo.netSix.0.bias"]
    tensors["netTwo.netSeven.0.bias"] = np.zeros(2)
    tensors["netOne.netOne.0.weight"] = np.zeros(1)
    with pytest.raises(ConvertError) as e:
        check(tensors)
    msg = str(e.value)
    assert "netTwo.netSix.0.bias" in msg and "'netOne.netOne.0.weight', 'netTwo.netSeven.0.bias'" in msg


def test_unknown_dtype_is_rejected():
    with pytest.raises(ConvertError, match="bf8"):
        convert(official_state(), "bf8")


def test_command_line_on_an_npz(tmp_path):
    npz = str(tmp_path / "state.npz")
    np.savez(npz, **official_state(2))
    out = str(tmp_path / "pwc.safetensors")
    script = os.path.join(ROOT, "weights_format", "convert_pwc.py")
    run = subprocess.run([sys.executable, script, npz, out, "--dtype", "f16"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    with safe_open(out, "np") as f:
        assert f.metadata()["source"] == "state.npz"
    bad = dict(official_state(2))
    del bad["moduleTwo.moduleOne.0.weight"]
    np.savez(npz, **bad)
    run = subprocess.run([sys.executable, script, npz, out], capture_output=True, text=True)
    assert run.returncode != 0 and "netTwo.netOne.0.weight" in run.stderr
