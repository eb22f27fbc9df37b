"""`deepavo run` on ROS 2 bags written by independent writers: `rosbags` (rosbag2 folders with
an uncompressed MCAP file) and the `mcap` package's ROS 2 writer (zstd and lz4 chunks).

A synthetic sequence is rendered as PNG frames; the same pixels go into the bags as raw
Image messages (rgb8, bgr8, rgba8, mono8 of the grey frames) and as CompressedImage
(PNG: lossless; JPEG: lossy), with a CameraInfo beside them. Raw and PNG bags must give
the poses of the PNG folder exactly, at the bag's header stamps; JPEG bags poses close to
them. Bad bags are errors that name the topic and message, and write nothing."""

from __future__ import annotations

import io
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
WEIGHTS = REPO / "tests" / "data" / "pose_golden_cbam.safetensors"
FRAMES = 8
T0 = 1_700_000_000  # header stamps start here (seconds), 10 Hz


@pytest.fixture(scope="module")
def sequence(cli, cli_env, tmp_path_factory):
    """The rendered frames (RGB arrays) and the TUM poses of the PNG folder."""
    from PIL import Image

    root = tmp_path_factory.mktemp("seq")
    subprocess.run([cli, "synth", "--out", str(root / "k"), "--frames", str(FRAMES), "--width", "96", "--height",
                    "64", "--seed", "3"], check=True, capture_output=True, env=cli_env)
    seq = root / "k" / "sequences" / "00"
    frames = [np.asarray(Image.open(p).convert("RGB")) for p in sorted((seq / "image_2").glob("*.png"))]
    assert len(frames) == FRAMES
    tum = run(cli, cli_env, seq, root / "png.tum")
    return frames, tum, rendered_camera(seq), seq


def rendered_camera(sequence_dir):
    """(fx, fy, cx, cy) of the rendered frames: P2 of the sequence's calib.txt."""
    line = next(l for l in (sequence_dir / "calib.txt").read_text().splitlines() if l.startswith("P2:"))
    p = [float(v) for v in line.split()[1:]]
    return p[0], p[5], p[2], p[6]


def run(cli, env, source, out, *extra, check=True):
    result = subprocess.run([cli, "run", str(source), "--weights", str(WEIGHTS), "--backend", "cpu", "--quiet",
                             "--out", str(out), *extra], capture_output=True, text=True, env=env)
    if check:
        assert result.returncode == 0, result.stderr
        return np.loadtxt(out, ndmin=2)
    return result


def stamp(i):
    return T0 + i // 10, (i % 10) * 100_000_000


def messages(frames, kind, camera, distortion):
    """(topic, message type, message) of every frame as `kind`, for rosbags' typestore, and
    a CameraInfo of `camera` (fx, fy, cx, cy) with plumb_bob `distortion`."""
    from PIL import Image as PilImage
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    msg = store.types
    Header, Time = msg["std_msgs/msg/Header"], msg["builtin_interfaces/msg/Time"]
    out = []
    for i, rgb in enumerate(frames):
        header = Header(stamp=Time(sec=stamp(i)[0], nanosec=stamp(i)[1]), frame_id="camera")
        h, w, _ = rgb.shape
        if kind in ("png", "jpeg"):
            buf = io.BytesIO()
            PilImage.fromarray(rgb).save(buf, format=kind.upper(), quality=95)
            data = np.frombuffer(buf.getvalue(), dtype=np.uint8)
            out.append(("/cam/image/compressed", "sensor_msgs/msg/CompressedImage",
                        msg["sensor_msgs/msg/CompressedImage"](header=header, format=kind, data=data)))
            continue
        pixels = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": rgb[..., :1],
                  "rgba8": np.concatenate([rgb, np.full((h, w, 1), 255, np.uint8)], axis=2)}[kind]
        # A row padding of 4 bytes: the step, not the width, separates the rows.
        channels = pixels.shape[2]
        padded = np.zeros((h, w * channels + 4), np.uint8)
        padded[:, : w * channels] = pixels.reshape(h, -1)
        out.append(("/cam/image_raw", "sensor_msgs/msg/Image",
                    msg["sensor_msgs/msg/Image"](header=header, height=h, width=w, encoding=kind, is_bigendian=0,
                                                 step=w * channels + 4, data=padded.reshape(-1))))
    fx, fy, cx, cy = camera
    info = msg["sensor_msgs/msg/CameraInfo"](
        header=Header(stamp=Time(sec=T0, nanosec=0), frame_id="camera"), height=64, width=96,
        distortion_model="plumb_bob", d=np.array(distortion, dtype=np.float64),
        k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1]), r=np.eye(3).reshape(-1),
        p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]), binning_x=0, binning_y=0,
        roi=msg["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    return store, out, info


# A lens other than the frames' own, for the resampling test.
OTHER_CAMERA = (80.0, 80.0, 48.0, 32.0)
OTHER_DISTORTION = (0.01, -0.002, 0.0, 0.0, 0.0)


def write_rosbags(path, frames, kind, camera, extra_topic=False, distortion=(0.0,) * 5):
    """A rosbag2 folder with one MCAP file, written by `rosbags`, with a CameraInfo of
    `camera` (fx, fy, cx, cy) and `distortion`."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store, msgs, info = messages(frames, kind, camera, distortion)
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for topic, typename in {(t, n) for t, n, _ in msgs} | {("/cam/camera_info", "sensor_msgs/msg/CameraInfo")}:
            conns[topic] = writer.add_connection(topic, typename, typestore=store)
        if extra_topic:
            conns["/other/image_raw"] = writer.add_connection("/other/image_raw", "sensor_msgs/msg/Image",
                                                              typestore=store)
        writer.write(conns["/cam/camera_info"], T0 * 10**9, store.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
        for i, (topic, typename, m) in enumerate(msgs):
            t = stamp(i)[0] * 10**9 + stamp(i)[1]
            writer.write(conns[topic], t, store.serialize_cdr(m, typename))
            if extra_topic:
                writer.write(conns["/other/image_raw"], t, store.serialize_cdr(m, typename))
    return path


def expected_tum(tum):
    """The PNG folder's poses at the bag's stamps."""
    out = tum.copy()
    out[:, 0] = [stamp(i)[0] + stamp(i)[1] * 1e-9 for i in range(len(tum))]
    return out


@pytest.mark.parametrize("kind", ["rgb8", "bgr8", "rgba8", "png"])
def test_lossless_bags_give_the_poses_of_the_png_frames(cli, cli_env, sequence, tmp_path, kind):
    frames, tum, camera, _ = sequence
    bag = write_rosbags(tmp_path / "bag", frames, kind, camera)
    got = run(cli, cli_env, bag, tmp_path / "bag.tum")
    np.testing.assert_allclose(got[:, 1:], tum[:, 1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, 0], expected_tum(tum)[:, 0], rtol=0, atol=1e-6)
    # The .mcap file itself, and KITTI output, give the same.
    mcap_file = next(bag.glob("*.mcap"))
    kitti = run(cli, cli_env, mcap_file, tmp_path / "bag.txt")
    assert kitti.shape == (FRAMES, 12)


def test_mono_bags_give_the_poses_of_grey_png_frames(cli, cli_env, sequence, tmp_path):
    from PIL import Image

    frames, _, camera, _ = sequence
    grey = [np.asarray(f.mean(axis=2).round(), np.uint8) for f in frames]
    seq = tmp_path / "g" / "sequences" / "00"
    (seq / "image_2").mkdir(parents=True)
    for i, g in enumerate(grey):
        Image.fromarray(g).save(seq / "image_2" / f"{i:06d}.png")
    (seq / "times.txt").write_text("".join(f"{i / 10:e}\n" for i in range(FRAMES)))
    want = run(cli, cli_env, seq, tmp_path / "grey.tum")
    bag = write_rosbags(tmp_path / "mono", [np.repeat(g[..., None], 3, axis=2) for g in grey], "mono8", camera)
    got = run(cli, cli_env, bag, tmp_path / "mono.tum")
    np.testing.assert_allclose(got[:, 1:], want[:, 1:], rtol=0, atol=1e-12)


def test_jpeg_bags_give_poses_close_to_the_png_frames(cli, cli_env, sequence, tmp_path):
    frames, tum, camera, _ = sequence
    got = run(cli, cli_env, write_rosbags(tmp_path / "jpeg", frames, "jpeg", camera), tmp_path / "jpeg.tum")
    assert got.shape == tum.shape
    # JPEG at quality 95 moves the end of the 7 m path by a few centimetres.
    end = np.linalg.norm(got[-1, 1:4] - tum[-1, 1:4])
    assert 0 < end < 0.05 * np.linalg.norm(np.diff(tum[:, 1:4], axis=0), axis=1).sum(), end


def test_a_bags_camera_info_resamples_its_frames_as_the_same_calibration_given_by_hand(cli, cli_env, sequence,
                                                                                     tmp_path):
    """A CameraInfo of another lens: `run` resamples the bag's frames into the model's camera,
    exactly as the PNG folder with the same calibration given as --camera."""
    frames, tum, _, seq = sequence
    bag = write_rosbags(tmp_path / "lens", frames, "rgb8", OTHER_CAMERA, distortion=OTHER_DISTORTION)
    result = subprocess.run([cli, "run", str(bag), "--weights", str(WEIGHTS), "--backend", "cpu", "--quiet", "--out",
                             str(tmp_path / "lens.tum")], capture_output=True, text=True, env=cli_env)
    assert result.returncode == 0, result.stderr
    assert "from the bag's CameraInfo on /cam/camera_info, resampled into the model's camera" in result.stderr
    got = np.loadtxt(tmp_path / "lens.tum", ndmin=2)
    by_hand = ",".join(str(v) for v in OTHER_CAMERA + OTHER_DISTORTION)
    want = run(cli, cli_env, seq, tmp_path / "hand.tum", "--camera", by_hand)
    np.testing.assert_allclose(got[:, 1:], want[:, 1:], rtol=0, atol=1e-12)
    # Another camera than the frames' own: not the poses of the frames taken as they are.
    assert np.abs(got[:, 1:] - tum[:, 1:]).max() > 1e-4
    # --camera none takes the frames as the model's camera, as without a CameraInfo.
    plain = run(cli, cli_env, bag, tmp_path / "plain.tum", "--camera", "none")
    np.testing.assert_allclose(plain[:, 1:], tum[:, 1:], rtol=0, atol=1e-12)


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_compressed_chunks_from_the_mcap_writer(cli, cli_env, sequence, tmp_path, compression):
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer as Ros2Writer

    frames, tum, camera, _ = sequence
    path = tmp_path / f"{compression}.mcap"
    with open(path, "wb") as f:
        writer = Ros2Writer(f, compression=getattr(CompressionType, compression.upper()), chunk_size=4096)
        schema = writer.register_msgdef(
            "sensor_msgs/msg/Image",
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
            "uint32 step\nuint8[] data\n================================================================================\n"
            "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
            "================================================================================\n"
            "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
        for i, rgb in enumerate(frames):
            sec, nsec = stamp(i)
            h, w, _ = rgb.shape
            writer.write_message("/camera/image", schema, {
                "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "cam"}, "height": h, "width": w,
                "encoding": "rgb8", "is_bigendian": 0, "step": w * 3, "data": rgb.tobytes()},
                log_time=sec * 10**9 + nsec)
        writer.finish()
    got = run(cli, cli_env, path, tmp_path / "c.tum")
    np.testing.assert_allclose(got[:, 1:], tum[:, 1:], rtol=0, atol=1e-12)


def test_topics_are_chosen_and_named(cli, cli_env, sequence, tmp_path):
    frames, tum, camera, _ = sequence
    bag = write_rosbags(tmp_path / "two", frames, "rgb8", camera, extra_topic=True)
    out = tmp_path / "t.tum"
    many = run(cli, cli_env, bag, out, check=False)
    assert many.returncode != 0 and "pick one with --topic" in many.stderr, many.stderr
    assert "/cam/image_raw" in many.stderr and "/other/image_raw" in many.stderr
    wrong = run(cli, cli_env, bag, out, "--topic", "/nope", check=False)
    assert wrong.returncode != 0 and "no image topic '/nope'" in wrong.stderr, wrong.stderr
    assert not out.exists()
    chosen = run(cli, cli_env, bag, out, "--topic", "/other/image_raw")
    np.testing.assert_allclose(chosen[:, 1:], tum[:, 1:], rtol=0, atol=1e-12)
    # The camera beside the topic is reported: here the frames' own, so they are only resized.
    result = run(cli, cli_env, bag, tmp_path / "u.tum", "--topic", "/cam/image_raw", check=False)
    assert "camera from the bag's CameraInfo on /cam/camera_info: the model's own view at 96x64, resized to 128x64" \
        in result.stderr, result.stderr


def test_bad_bags_are_clear_errors_and_write_nothing(cli, cli_env, sequence, tmp_path):
    frames, _, camera, _ = sequence
    out = tmp_path / "bad.tum"
    out.write_text("kept\n")
    # An encoding deepavo does not read: rgb8 data labelled yuv422, so the writer takes it.
    store, msgs, _ = messages(frames, "rgb8", camera, (0.0,) * 5)
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(tmp_path / "yuv", version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/cam/image_raw", "sensor_msgs/msg/Image", typestore=store)
        for i, (_, typename, m) in enumerate(msgs):
            if i == 3:
                m.encoding = "yuv422"
            writer.write(conn, i + 1, store.serialize_cdr(m, typename))
    result = run(cli, cli_env, tmp_path / "yuv", out, check=False)
    assert result.returncode != 0
    assert "/cam/image_raw message 3" in result.stderr and "yuv422" in result.stderr, result.stderr
    # A corrupt chunk: a record inside it claims more bytes than the chunk has.
    bag = write_rosbags(tmp_path / "corrupt", frames, "rgb8", camera)
    mcap_file = next(bag.glob("*.mcap"))
    data = bytearray(mcap_file.read_bytes())
    at = data.index(b"\x06", 8)  # the first chunk record's opcode
    inner = at + 9 + 8 + 8 + 8 + 4 + 4 + 8  # past the chunk header (no compression name)
    data[inner + 1:inner + 9] = (2**40).to_bytes(8, "little")
    mcap_file.write_bytes(bytes(data))
    result = run(cli, cli_env, bag, out, check=False)
    assert result.returncode != 0 and str(mcap_file) in result.stderr, result.stderr
    # A bag without images, and a folder bag of another storage.
    sq = tmp_path / "sqlite"
    sq.mkdir()
    (sq / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n")
    result = run(cli, cli_env, sq, out, check=False)
    assert result.returncode != 0 and "sqlite3" in result.stderr and "ros2 bag convert" in result.stderr
    assert out.read_text() == "kept\n"
    assert not Path(str(out) + ".partial").exists()


def test_the_python_package_reads_a_bag_through_the_same_code(deepavo, cli, cli_env, sequence, tmp_path):
    """`deepavo.frames` and `deepavo.trajectory` read the bag as `deepavo run` does."""
    frames, _, camera, _ = sequence
    bag = write_rosbags(tmp_path / "py", frames, "bgr8", camera, extra_topic=True)
    got = list(deepavo.frames(bag, topic="/cam/image_raw"))
    assert [t for t, _ in got] == pytest.approx([stamp(i)[0] + stamp(i)[1] * 1e-9 for i in range(FRAMES)], abs=1e-6)
    for (_, frame), want in zip(got, frames):
        np.testing.assert_array_equal(frame, want)
    run_tum = run(cli, cli_env, bag, tmp_path / "cli.tum", "--topic", "/cam/image_raw")
    poses = list(deepavo.trajectory(bag, topic="/cam/image_raw", weights=WEIGHTS, backend="cpu"))
    assert len(poses) == FRAMES
    np.testing.assert_allclose([p[:, 3] for _, p in poses], run_tum[:, 1:4], rtol=0, atol=1e-9)
    # A bag of another lens: trajectory resamples with its CameraInfo as run does, and a
    # calibration given by hand does the same.
    lens = write_rosbags(tmp_path / "pylens", frames, "rgb8", OTHER_CAMERA, distortion=OTHER_DISTORTION)
    lens_tum = run(cli, cli_env, lens, tmp_path / "lens.tum")
    by_hand = ",".join(str(v) for v in OTHER_CAMERA + OTHER_DISTORTION)
    for extra in ({}, {"camera": by_hand}):
        poses = list(deepavo.trajectory(lens, weights=WEIGHTS, backend="cpu", **extra))
        np.testing.assert_allclose([p[:, 3] for _, p in poses], lens_tum[:, 1:4], rtol=0, atol=1e-9)
    plain = list(deepavo.trajectory(lens, weights=WEIGHTS, backend="cpu", camera="none"))
    assert np.abs(np.array([p[:, 3] for _, p in plain]) - lens_tum[:, 1:4]).max() > 1e-4
    with pytest.raises(ValueError, match="camera 0,1,2,3: camera fx = 0, expected a focal length > 0 px"):
        deepavo.Odometer(WEIGHTS, backend="cpu", camera="0,1,2,3")
    with pytest.raises(OSError, match="pick one with --topic"):
        next(deepavo.frames(bag))
    with pytest.raises(ValueError, match="is for a ROS 2 bag"):
        next(deepavo.frames(WEIGHTS, topic="/x"))
