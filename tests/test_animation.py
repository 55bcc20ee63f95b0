"""The HTML animation: decoded from the page itself and compared with independent kinematics.

The page embeds Meshcat's commands as base64 msgpack blobs; a small decoder below (msgpack is
not a dependency) reads them back, so the tests check what a browser would play: one key per
frame for every body, each at the forward kinematics of the (exaggerated) joint positions
computed here with a separate rigid plant and numpy interpolation.
"""

import base64
import re
import struct

import numpy as np
import pytest

from drake_jointest.experiments import animation
from drake_jointest.experiments.animation import TRUTH_NAME, write_animation_html
from drake_jointest.fileio import OutputExistsError
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError, DataError

# --- a minimal msgpack decoder (the subset Meshcat emits) ---------------------------------

_FIXED = {0xca: ">f", 0xcb: ">d", 0xcc: ">B", 0xcd: ">H", 0xce: ">I", 0xcf: ">Q",
          0xd0: ">b", 0xd1: ">h", 0xd2: ">i", 0xd3: ">q"}
_SIZED = {0xd9: ">B", 0xda: ">H", 0xdb: ">I", 0xc4: ">B", 0xc5: ">H", 0xc6: ">I",
          0xdc: ">H", 0xdd: ">I", 0xde: ">H", 0xdf: ">I", 0xc7: ">B", 0xc8: ">H", 0xc9: ">I"}
_FIXEXT = {0xd4: 1, 0xd5: 2, 0xd6: 4, 0xd7: 8, 0xd8: 16}


def _decode(b: bytes, i: int):
    c = b[i]
    i += 1
    if c <= 0x7f:
        return c, i
    if c >= 0xe0:
        return c - 0x100, i
    if c <= 0x8f:
        return _decode_map(b, i, c & 0x0f)
    if c <= 0x9f:
        return _decode_array(b, i, c & 0x0f)
    if c <= 0xbf:
        n = c & 0x1f
        return b[i:i + n].decode(), i + n
    if c == 0xc0:
        return None, i
    if c in (0xc2, 0xc3):
        return c == 0xc3, i
    if c in _FIXED:
        return struct.unpack_from(_FIXED[c], b, i)[0], i + struct.calcsize(_FIXED[c])
    if c in _FIXEXT:
        n = _FIXEXT[c]
        return (b[i], b[i + 1:i + 1 + n]), i + 1 + n
    n = struct.unpack_from(_SIZED[c], b, i)[0]
    i += struct.calcsize(_SIZED[c])
    if c in (0xd9, 0xda, 0xdb):
        return b[i:i + n].decode(), i + n
    if c in (0xc4, 0xc5, 0xc6):
        return b[i:i + n], i + n
    if c in (0xdc, 0xdd):
        return _decode_array(b, i, n)
    if c in (0xde, 0xdf):
        return _decode_map(b, i, n)
    return (b[i], b[i + 1:i + 1 + n]), i + 1 + n  # ext: (type code, payload)


def _decode_array(b, i, n):
    out = []
    for _ in range(n):
        v, i = _decode(b, i)
        out.append(v)
    return out, i


def _decode_map(b, i, n):
    out = {}
    for _ in range(n):
        k, i = _decode(b, i)
        out[k], i = _decode(b, i)
    return out, i


def meshcat_commands(page: str) -> list[dict]:
    """Every command embedded in a Meshcat static page, decoded."""
    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)', page)
    commands = []
    for blob in blobs:
        data = base64.b64decode(blob)
        command, end = _decode(data, 0)
        assert end == len(data)
        commands.append(command)
    return commands


# --- helpers -------------------------------------------------------------------------------

def _reference_link_poses(model, t, q, frame_times, body_name):
    """p_WB and R_WB of ``body_name`` at each frame time, from np.interp per joint and a
    separate rigid plant."""
    robot = MakeRigidRobot(model)
    context = robot.plant.CreateDefaultContext()
    body = robot.plant.GetBodyByName(body_name)
    q_frames = np.column_stack([np.interp(frame_times, t, q[:, j]) for j in range(q.shape[1])])
    poses = []
    for qk in q_frames:
        robot.plant.SetPositions(context, qk)
        poses.append(robot.plant.EvalBodyPoseInWorld(context, body))
    return poses


def _track(animation_command, path, name):
    (entry,) = [a for a in animation_command["animations"] if a["path"] == path]
    (track,) = [tr for tr in entry["clip"]["tracks"] if tr["name"] == name]
    return entry["clip"], track["keys"]


def _fanuc_trajectory(duration=0.62, num_samples=207):
    t = np.linspace(0.0, duration, num_samples)
    q_true = 0.4 * np.sin(np.outer(t, np.arange(1, 7)) + np.arange(6))
    deflection = 1e-3 * np.cos(np.outer(t, [3.0, 1.0, 2.0, 5.0, 4.0, 6.0]))
    return t, q_true, q_true + deflection


# --- tests ---------------------------------------------------------------------------------

def test_fanuc_page_plays_every_frame_at_the_exaggerated_ghost_pose(tmp_path):
    t, q_true, q_kkf = _fanuc_trajectory()
    exaggeration, fps = 40.0, 50.0
    path = write_animation_html(tmp_path / "a.html", t=t, q_true=q_true,
                                ghosts={"kkf": q_kkf}, frame_rate_hz=fps,
                                exaggeration=exaggeration)
    page = path.read_text()
    # Standalone: no external script or style, every asset is inline.
    assert not re.search(r'<(script|link)[^>]+(src|href)\s*=', page)
    assert "x40" in page[:2000]  # the factor is stated in the title
    (anim,) = [c for c in meshcat_commands(page) if c["type"] == "set_animation"]

    # 32 frames on [0, 0.62]; frame 29 (0.58 s) is where floor(0.58 * 50) = 28 in floating
    # point, so a recording time of k / fps would lose that frame.
    frame_times = np.arange(32) / fps
    q_drawn = q_true + exaggeration * (q_kkf - q_true)
    for name, q in ((TRUTH_NAME, q_true), ("kkf", q_drawn)):
        path_6 = f"/drake/visualizer/{name}/fanuc_m16ib20/link_6"
        clip, positions = _track(anim, path_6, ".position")
        _, quaternions = _track(anim, path_6, ".quaternion")
        assert clip["fps"] == fps
        assert [key["time"] for key in positions] == list(range(frame_times.size))
        for key_p, key_q, X_WB in zip(positions, quaternions,
                                      _reference_link_poses("fanuc_m16ib20", t, q, frame_times,
                                                            "link_6")):
            np.testing.assert_allclose(key_p["value"], X_WB.translation(), atol=1e-9)
            wxyz = X_WB.rotation().ToQuaternion().wxyz()
            xyzw = np.array(key_q["value"])
            sign = np.sign(xyzw @ np.r_[wxyz[1:], wxyz[0]])
            np.testing.assert_allclose(sign * xyzw, np.r_[wxyz[1:], wxyz[0]], atol=1e-9)
    # The exaggeration is visible: the drawn ghost is far from the truth at the wrist.
    _, truth_keys = _track(anim, f"/drake/visualizer/{TRUTH_NAME}/fanuc_m16ib20/link_6",
                           ".position")
    _, ghost_keys = _track(anim, "/drake/visualizer/kkf/fanuc_m16ib20/link_6", ".position")
    gap = np.linalg.norm(np.subtract([k["value"] for k in ghost_keys],
                                     [k["value"] for k in truth_keys]), axis=1)
    assert gap.max() > 0.02


def test_ghosts_are_translucent_in_their_colours_and_the_truth_is_opaque(tmp_path):
    t, q_true, q_kkf = _fanuc_trajectory(duration=0.06, num_samples=21)
    path = write_animation_html(tmp_path / "a.html", t=t, q_true=q_true,
                                ghosts={"kkf": q_kkf, "motor_only": q_true - 1e-3},
                                ghost_colors={"motor_only": (0.0, 0.0, 1.0, 0.25)})
    page = path.read_text()
    materials = {}
    for command in meshcat_commands(page):
        if command["type"] == "set_object" and command["path"].startswith("/drake/visualizer/"):
            name = command["path"].split("/")[3]
            materials.setdefault(name, []).extend(command["object"]["materials"])
    assert set(materials) == {TRUTH_NAME, "kkf", "motor_only"}
    r, g, b, a = animation.DEFAULT_GHOST_COLORS[0]  # kkf takes the first default colour
    expected = {"kkf": ((r, g, b), a), "motor_only": ((0.0, 0.0, 1.0), 0.25)}
    for name, (rgb, alpha) in expected.items():
        assert len(materials[name]) == 7  # base and six links
        for material in materials[name]:
            hex_rgb = material["color"]  # 0xRRGGBB; allow either rounding of 255·c
            channels = [(hex_rgb >> 16) & 0xff, (hex_rgb >> 8) & 0xff, hex_rgb & 0xff]
            np.testing.assert_allclose(channels, 255 * np.array(rgb), atol=1.0)
            assert material["transparent"] is True
            assert material["opacity"] == pytest.approx(alpha)
    assert all(m["opacity"] == 1.0 and not m["transparent"] for m in materials[TRUTH_NAME])
    assert "ghost: motor_only" in page and "ghost: kkf" in page  # the legend


def test_two_link_page_draws_the_tcp_trail_of_each_robot(tmp_path):
    t = np.linspace(0.0, 0.3, 31)
    q_true = np.column_stack([0.5 * t, -t ** 2])
    q_ghost = q_true + [2e-3, -1e-3]
    fps = 20.0
    path = write_animation_html(tmp_path / "two.html", model="planar_2link", t=t,
                                q_true=q_true, ghosts={"estimate": q_ghost},
                                frame_rate_hz=fps, exaggeration=5.0)
    page = path.read_text()
    assert "<title>planar_2link" in page
    lines = {c["path"]: c for c in meshcat_commands(page)
             if c["type"] == "set_object" and c["path"].startswith(animation.TRAILS_PATH)}
    assert set(lines) == {f"{animation.TRAILS_PATH}/{TRUTH_NAME}",
                          f"{animation.TRAILS_PATH}/estimate"}
    frame_times = np.arange(7) / fps  # 0 .. 0.3 s
    # The 2-link tip: (0.5 cos q1 + 0.4 cos(q1 + q2), 0, -(0.5 sin q1 + 0.4 sin(q1 + q2)))
    # (rotation about +y turns +x towards -z).
    for name, q in ((TRUTH_NAME, q_true), ("estimate", q_true + 5.0 * (q_ghost - q_true))):
        q1 = np.interp(frame_times, t, q[:, 0])
        q12 = q1 + np.interp(frame_times, t, q[:, 1])
        p_WT = np.column_stack([0.5 * np.cos(q1) + 0.4 * np.cos(q12), 0 * q1,
                                -(0.5 * np.sin(q1) + 0.4 * np.sin(q12))])
        geometry = lines[f"{animation.TRAILS_PATH}/{name}"]["object"]["geometries"][0]
        _, payload = geometry["data"]["attributes"]["position"]["array"]
        vertices = np.frombuffer(payload, dtype="<f4").reshape(-1, 3)
        np.testing.assert_allclose(vertices, p_WT, atol=1e-6)  # float32 storage


def test_refuses_to_overwrite_without_force(tmp_path):
    t, q_true, q_kkf = _fanuc_trajectory(duration=0.03, num_samples=11)
    target = tmp_path / "a.html"
    target.write_text("old")
    with pytest.raises(OutputExistsError):
        write_animation_html(target, t=t, q_true=q_true, ghosts={"kkf": q_kkf})
    assert target.read_text() == "old"
    write_animation_html(target, t=t, q_true=q_true, ghosts={"kkf": q_kkf}, force=True)
    assert "kkf" in target.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.html"]


@pytest.mark.parametrize("change, error, words", [
    (dict(q_true=np.zeros((15, 5))), DataError, "q_true"),
    (dict(ghosts={"kkf": np.zeros((14, 6))}), DataError, "ghosts['kkf']"),
    (dict(ghosts={"kkf": np.full((15, 6), np.nan)}), DataError, "ghosts['kkf'][0, 0]"),
    (dict(t=np.zeros((15, 1))), DataError, "t must"),
    (dict(t=np.r_[np.arange(14.0), 5.0]), DataError, "t[14]"),
    (dict(ghosts={"bad name": np.zeros((15, 6))}), ConfigError, "'bad name'"),
    (dict(ghosts={TRUTH_NAME: np.zeros((15, 6))}), ConfigError, "'truth'"),
    (dict(ghost_colors={"kkf": (1, 0, 0)}), ConfigError, "ghost_colors['kkf']"),
    (dict(ghost_colors={"other": (1, 0, 0, 1)}), ConfigError, "'other'"),
    (dict(exaggeration=0.0), ConfigError, "exaggeration"),
    (dict(frame_rate_hz=-1.0), ConfigError, "frame_rate_hz"),
    (dict(trail_frame="no_such_frame"), ConfigError, "no_such_frame"),
    (dict(model="no_such_model"), FileNotFoundError, "no_such_model"),
])
def test_rejects_bad_input_and_leaves_nothing_behind(tmp_path, change, error, words):
    arguments = dict(t=np.arange(15) * 0.01, q_true=np.zeros((15, 6)),
                     ghosts={"kkf": np.zeros((15, 6))})
    arguments.update(change)
    with pytest.raises(error, match=re.escape(words)):
        write_animation_html(tmp_path / "a.html", **arguments)
    assert list(tmp_path.iterdir()) == []


def test_a_late_failure_keeps_the_old_file(tmp_path, monkeypatch):
    t, q_true, q_kkf = _fanuc_trajectory(duration=0.03, num_samples=11)
    target = tmp_path / "a.html"
    target.write_text("old")

    def fail(*args, **kwargs):
        raise RuntimeError("disk full")

    # After the whole recording, while the page is being assembled.
    monkeypatch.setattr(animation, "_annotate", fail)
    with pytest.raises(RuntimeError, match="disk full"):
        write_animation_html(target, t=t, q_true=q_true, ghosts={"kkf": q_kkf}, force=True)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.html"]
