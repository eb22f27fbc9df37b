"""The Python package against the CLI: the wheel is built with maturin and installed into a
temporary folder, then `Odometer.push`, `deepavo.flow` and `deepavo.evaluate` are compared
with `deepavo run`, `deepavo flow` and `deepavo eval --json` on the same synthetic frames,
and bad arrays must raise ValueError saying what was expected."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def write_png(path: Path, rgb: np.ndarray) -> None:
    """An 8-bit RGB PNG (filter 0 on every row)."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[r].tobytes() for r in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def read_flo(path: Path) -> np.ndarray:
    data = path.read_bytes()
    magic, w, h = struct.unpack("<fii", data[:12])
    assert magic == 202021.25
    return np.frombuffer(data[12:], dtype="<f4").reshape(h, w, 2)


def drive(frames: int, width: int = 320, height: int = 96, seed: int = 3) -> list[np.ndarray]:
    """Frames of a smooth random texture, zooming in (forward motion) and panning."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (height // 4 + 8, width // 4 + 8, 3)).astype(np.float64)
    texture = np.kron(coarse, np.ones((4, 4, 1)))
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    out = []
    for t in range(frames):
        zoom = 1.0 - 0.01 * t
        sy = np.clip(((ys - height / 2) * zoom + height / 2 + 8).astype(int), 0, texture.shape[0] - 1)
        sx = np.clip(((xs - width / 2) * zoom + width / 2 + 8 + 0.7 * t).astype(int), 0, texture.shape[1] - 1)
        out.append(np.ascontiguousarray(texture[sy, sx].astype(np.uint8)))
    return out


def test_odometer_push_matches_deepavo_run(deepavo, cli, tmp_path):
    frames = drive(12)
    images = tmp_path / "seq" / "image_2"
    images.mkdir(parents=True)
    for k, f in enumerate(frames):
        write_png(images / f"{k:06d}.png", f)
    out = tmp_path / "run.txt"
    subprocess.run([cli, "run", str(tmp_path / "seq"), "--backend", "cpu", "--quiet", "--out", str(out)], check=True)
    expected = np.loadtxt(out).reshape(-1, 3, 4)

    odo = deepavo.Odometer(backend="cpu")
    assert "CPU" in odo.describe()
    steps = [odo.push(f) for f in frames[:1]]
    poses = [odo.pose]
    for f in frames[1:]:
        steps.append(odo.push(f))
        poses.append(odo.pose)
    assert steps[0] is None and all(isinstance(s, tuple) and len(s) == 2 for s in steps[1:])
    assert odo.frames == 12
    np.testing.assert_allclose(np.stack(poses), expected, rtol=0, atol=1e-6)
    assert abs(expected[-1, 2, 3]) + abs(expected[-1, 0, 3]) > 0.05, "the odometer saw no motion"

    odo.reset()
    assert odo.frames == 0 and odo.push(frames[0]) is None
    np.testing.assert_array_equal(odo.pose, np.eye(3, 4))


def test_flow_matches_deepavo_flow(deepavo, cli, tmp_path):
    a, b = drive(2, width=96, height=64, seed=5)
    write_png(tmp_path / "a.png", a)
    write_png(tmp_path / "b.png", b)
    subprocess.run(
        [cli, "flow", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--backend", "cpu", "--out", str(tmp_path / "f.flo")],
        check=True,
        capture_output=True,
    )
    expected = read_flo(tmp_path / "f.flo")
    got = deepavo.flow(a, b, backend="cpu")
    assert got.shape == (64, 96, 2) and got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)
    assert np.abs(got).max() > 0.1, "the flow is all zero"
    subprocess.run(
        [cli, "flow", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--backend", "cpu", "--preset", "accurate",
         "--out", str(tmp_path / "g.flo")],
        check=True,
        capture_output=True,
    )
    accurate = deepavo.flow(a, b, backend="cpu", preset="accurate")
    np.testing.assert_allclose(accurate, read_flo(tmp_path / "g.flo"), rtol=0, atol=1e-6)
    assert np.abs(accurate - got).max() > 1e-3, "the two presets gave the same flow"
    # Settings change the preset's parameters as `--set` does.
    subprocess.run(
        [cli, "flow", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--backend", "cpu", "--set", "lk_steps=0",
         "--out", str(tmp_path / "h.flo")],
        check=True,
        capture_output=True,
    )
    unstepped = deepavo.flow(a, b, backend="cpu", settings={"lk_steps": 0})
    np.testing.assert_allclose(unstepped, read_flo(tmp_path / "h.flo"), rtol=0, atol=1e-6)
    assert np.abs(unstepped - got).max() > 1e-3, "the settings changed nothing"
    with pytest.raises(ValueError, match="unknown key 'stride'"):
        deepavo.flow(a, b, backend="cpu", settings={"stride": 2})
    with pytest.raises(ValueError, match="flow setting 'lk_steps=1 x=2': expected KEY=VALUE"):
        deepavo.flow(a, b, backend="cpu", settings={"lk_steps": "1 x=2"})


def test_evaluate_matches_deepavo_eval_json(deepavo, cli, tmp_path):
    n = 120
    phi = np.linspace(0, 0.6, n)
    gt = np.zeros((n, 3, 4))
    gt[:, 0, 0] = gt[:, 2, 2] = np.cos(phi)
    gt[:, 0, 2], gt[:, 2, 0] = -np.sin(phi), np.sin(phi)
    gt[:, 1, 1] = 1
    gt[:, 2, 3] = np.arange(n) * 1.1
    gt[:, 0, 3] = -np.cumsum(np.sin(phi)) * 0.2
    est = gt.copy()
    est[:, :, 3] *= 1.03
    est[:, 0, 3] += 0.05 * np.sin(np.arange(n))
    np.savetxt(tmp_path / "gt.txt", gt.reshape(n, 12), fmt="%.9e")
    np.savetxt(tmp_path / "est.txt", est.reshape(n, 12), fmt="%.9e")
    text = subprocess.run(
        [cli, "eval", "--gt", str(tmp_path / "gt.txt"), "--est", str(tmp_path / "est.txt"), "--json", "--align", "sim3"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    expected = json.loads(text)
    gt_file = np.loadtxt(tmp_path / "gt.txt").reshape(n, 3, 4)
    est_file = np.loadtxt(tmp_path / "est.txt")
    got = deepavo.evaluate(gt_file, est_file, align="sim3", name="gt")
    assert got.keys() == expected.keys()
    assert got["segments"] > 0 and got["t_rel_percent"] > 0

    def close(x, y, where):
        if isinstance(x, dict):
            assert x.keys() == y.keys(), where
            for k in x:
                close(x[k], y[k], f"{where}.{k}")
        elif isinstance(x, list):
            assert len(x) == len(y), where
            for i, (p, q) in enumerate(zip(x, y)):
                close(p, q, f"{where}[{i}]")
        elif isinstance(x, float):
            assert abs(x - y) <= 1e-9 * max(1.0, abs(y)), f"{where}: {x} vs {y}"
        else:
            assert x == y, where

    close(got, expected, "report")


def test_bad_arrays_raise_value_errors_that_say_what_was_expected(deepavo):
    odo = deepavo.Odometer(backend="cpu")
    frame = drive(1, width=64, height=48)[0]
    cases = [
        (frame.astype(np.float32), "uint8"),
        (np.zeros((48, 64, 4), np.uint8), "(H, W, 3)"),
        (frame[:, ::2], "C-contiguous"),
        (frame.tolist(), "numpy array"),
        (np.zeros((0, 64, 3), np.uint8), "at least one pixel"),
    ]
    for bad, needle in cases:
        with pytest.raises(ValueError, match=__import__("re").escape(needle)):
            odo.push(bad)
    assert odo.frames == 0
    odo.push(frame)
    with pytest.raises(ValueError, match="first frame is 64x48"):
        odo.push(np.zeros((48, 32, 3), np.uint8))
    with pytest.raises(ValueError, match="img2: shape"):
        deepavo.flow(frame, frame[:, :32].copy())
    with pytest.raises(ValueError, match="expected one of dis, odometry, accurate"):
        deepavo.flow(frame, frame, preset="fast")
    with pytest.raises(ValueError, match="expected one of auto, gpu, cpu"):
        deepavo.Odometer(backend="tpu")
    with pytest.raises(ValueError, match=r"\(N, 3, 4\) or \(N, 12\)"):
        deepavo.evaluate(np.zeros((5, 3, 3)), np.zeros((5, 3, 3)))
    with pytest.raises(ValueError, match="not a rotation"):
        deepavo.evaluate(np.zeros((5, 12)), np.zeros((5, 12)))
    with pytest.raises(FileNotFoundError, match="no-such.safetensors"):
        deepavo.Odometer(weights="no-such.safetensors")


def test_the_engine_releases_the_gil(deepavo):
    a, b = drive(2, width=1226, height=370)
    started = threading.Event()
    call = []

    def work():
        started.set()
        begin = time.perf_counter()
        deepavo.flow(a, b, backend="cpu", preset="accurate")
        call.append((begin, time.perf_counter()))

    worker = threading.Thread(target=work)
    worker.start()
    started.wait()
    ticks = []
    while worker.is_alive():
        ticks.append(time.perf_counter())
    worker.join()
    (begin, end), length = call[0], call[0][1] - call[0][0]
    # With the GIL held inside the engine this thread could run only around the native call,
    # never in the middle half of it, however fast the machine is.
    middle = [t for t in ticks if begin + 0.25 * length < t < end - 0.25 * length]
    assert len(middle) > 100, (
        f"the main thread ran {len(middle)} loop iterations in the middle of a {length * 1e3:.0f} ms flow"
    )


def readme_block(heading: str, lang: str) -> str:
    section = (REPO / "README.md").read_text().split(heading, 1)[1]
    start = section.index(f"```{lang}\n") + len(f"```{lang}\n")
    return section[start : section.index("```", start)]


def test_the_readme_python_example_runs(deepavo, tmp_path):
    script = tmp_path / "example.py"
    script.write_text(readme_block("## Use from Python", "python"))
    site = str(Path(deepavo.__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=site + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "pose" in out.stdout, out.stdout
    # A library prints nothing of its own: why "auto" took the CPU backend is in describe().
    assert out.stderr == "", out.stderr


def test_version_is_the_workspace_version(deepavo):
    cargo = (REPO / "Cargo.toml").read_text()
    section = cargo.split("[workspace.package]", 1)[1]
    version = section.split('version = "', 1)[1].split('"', 1)[0]
    assert deepavo.__version__ == version
    assert "__version__" in deepavo.__all__


def test_huge_frames_are_refused_before_any_copy(deepavo):
    huge = np.zeros((100000, 100000), np.uint8)  # calloc'd lazily: 10 GB only if touched
    start = time.perf_counter()
    with pytest.raises(ValueError, match="at most 8192 pixels per side"):
        deepavo.Odometer(backend="cpu").push(huge)
    with pytest.raises(ValueError, match="33554432 pixels in all"):
        deepavo.flow(np.zeros((8192, 8192), np.uint8), np.zeros((8192, 8192), np.uint8), backend="cpu")
    assert time.perf_counter() - start < 5.0, "the bound was checked after copying the array"


def test_an_odometer_cannot_be_copied_or_pickled(deepavo):
    import copy
    import pickle

    odo = deepavo.Odometer(backend="cpu")
    for attempt in (copy.copy, copy.deepcopy, pickle.dumps):
        with pytest.raises(TypeError, match="cannot be"):
            attempt(odo)


def test_a_long_flow_can_be_interrupted(deepavo):
    import _thread
    import signal

    big = np.random.default_rng(1).integers(0, 256, (2048, 2048), dtype=np.uint8)
    # Python's own Ctrl-C handler, whatever the runner inherited: a shell that starts the
    # tests in the background without job control ignores SIGINT, and then Python never
    # installs it and interrupt_main does nothing.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.3, _thread.interrupt_main)
    try:
        timer.start()
        start = time.perf_counter()
        with pytest.raises(KeyboardInterrupt):
            deepavo.flow(big, big, backend="cpu", preset="accurate")
        assert time.perf_counter() - start < 3.0, "the interrupt waited for the whole flow"
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)


def test_timed_frames_give_tum_lines(deepavo):
    odo = deepavo.Odometer(backend="cpu")
    frames = drive(3)
    with pytest.raises(ValueError, match="no frame pushed yet"):
        odo.tum_line()
    odo.push(frames[0])
    with pytest.raises(ValueError, match="without a time"):
        odo.tum_line()
    odo.reset()
    for t, frame in zip((100.0, 100.1, 100.2), frames):
        odo.push(frame, time=t)
    fields = odo.tum_line().split()
    assert len(fields) == 8 and float(fields[0]) == pytest.approx(100.2)
    pose = odo.pose
    assert [float(v) for v in fields[1:4]] == pytest.approx([pose[0, 3], pose[1, 3], pose[2, 3]], abs=1e-12)
    q = np.array([float(v) for v in fields[4:]])
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    # A time that does not increase is refused and changes nothing.
    with pytest.raises(ValueError, match="does not follow"):
        odo.push(frames[0], time=100.2)
    assert odo.frames == 3
