"""`deepavo run`'s outputs read back by independent readers: the MCAP output by the Python
`mcap` package with its ROS 2 (CDR) decoder (every frame's PoseStamped and the final Path
must carry the poses and times of the TUM output of the same run), the TUM output by evo."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path


REPO = Path(__file__).resolve().parents[2]


ENV = dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))
WEIGHTS = REPO / "tests" / "data" / "pose_golden_cbam.safetensors"


def run_drive(cli, tmp_path, seed, outputs):
    """Renders a 6-frame drive (seed `seed`) and runs it once per output file name;
    returns the sequence folder."""
    subprocess.run([cli, "synth", "--out", str(tmp_path / "k"), "--frames", "6", "--width", "96", "--height", "64",
                    "--seed", str(seed)], check=True, capture_output=True, env=ENV)
    seq = tmp_path / "k" / "sequences" / "00"
    for out in outputs:
        subprocess.run([cli, "run", str(seq), "--weights", str(WEIGHTS), "--backend", "cpu", "--quiet", "--out",
                        str(tmp_path / out)], check=True, capture_output=True, env=ENV)
    return seq


def test_mcap_output_reads_back_with_the_mcap_package(cli, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    seq = run_drive(cli, tmp_path, 3, ("t.mcap", "t.tum"))
    tum = [list(map(float, line.split())) for line in (tmp_path / "t.tum").read_text().splitlines()]
    assert len(tum) == 6

    poses, paths = [], []
    with open(tmp_path / "t.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, ros in reader.iter_decoded_messages():
            if channel.topic == "/deepavo/pose":
                assert schema.name == "geometry_msgs/msg/PoseStamped"
                poses.append((message.log_time, ros))
            else:
                assert (channel.topic, schema.name) == ("/deepavo/path", "nav_msgs/msg/Path")
                paths.append(ros)
    assert len(poses) == 6 and len(paths) == 1
    for (log_time, ros), row in zip(poses, tum):
        stamp = ros.header.stamp.sec + ros.header.stamp.nanosec * 1e-9
        assert abs(stamp - row[0]) < 1e-6 and abs(log_time * 1e-9 - row[0]) < 1e-6
        assert ros.header.frame_id == "camera0"
        p, q = ros.pose.position, ros.pose.orientation
        got = [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
        assert max(abs(a - b) for a, b in zip(got, row[1:])) < 1e-9, (got, row)
    assert [s.pose.position.z for s in paths[0].poses] == [r.pose.position.z for _, r in poses]

    # MCAP is written whole at the end: a stream is refused before the work.
    bad = subprocess.run([cli, "run", str(seq), "--weights", str(WEIGHTS), "--backend", "cpu", "--quiet", "--out",
                          "/dev/stdout", "--format", "mcap"], capture_output=True, text=True, env=ENV)
    assert bad.returncode != 0 and "MCAP file is written whole" in bad.stderr


def test_tum_output_reads_with_evo(cli, tmp_path):
    """evo (an independent trajectory tool, PyPI) reads the TUM output: the same positions
    and rotations as the KITTI output of the same run, and the frames' times."""
    import numpy as np
    from evo.tools import file_interface

    seq = run_drive(cli, tmp_path, 5, ("t.tum", "t.txt"))
    tum = file_interface.read_tum_trajectory_file(str(tmp_path / "t.tum"))
    kitti = file_interface.read_kitti_poses_file(str(tmp_path / "t.txt"))
    assert tum.num_poses == kitti.num_poses == 6
    np.testing.assert_allclose(tum.positions_xyz, kitti.positions_xyz, rtol=0, atol=1e-9)
    for a, b in zip(tum.poses_se3, kitti.poses_se3):
        np.testing.assert_allclose(a[:3, :3], b[:3, :3], rtol=0, atol=1e-8)
    times = [float(line) for line in (seq / "times.txt").read_text().split()]
    np.testing.assert_allclose(tum.timestamps, times[:6], rtol=0, atol=1e-6)
    # The path moved: the comparison is not between identities.
    assert tum.path_length > 0.1
