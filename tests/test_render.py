"""Preview rendering: right size, not blank, silhouettes where the projection says, deterministic bytes,
clear errors for bad input."""

import os

import numpy as np
import pytest
from helpers import grid_cloth, model_of, run_cli

from cloth_warp import Simulator, Sphere
from cloth_warp.render import Frames, capture_frame, frames_from_simulator, render_frames

SIZE = 96  # pixels: small keeps the CPU test fast


def _flat_cloth_frames(sphere=None):
    spheres = [sphere] if sphere else []
    sim = Simulator(model_of([grid_cloth(9, center=(0.0, 0.5, 0.0), size=(1.0, 1.0))], "cpu", spheres=spheres))
    frames = frames_from_simulator(sim)
    capture_frame(frames, sim)
    return frames


def _cloth_mask(img):
    r, b = img[..., 0].astype(int), img[..., 2].astype(int)
    return (r - b) > 50  # the cloth's front colour is red; floor and sky are grey and blue


def test_image_size_and_not_blank():
    (img,) = render_frames(_flat_cloth_frames(), size=(SIZE + 20, SIZE), device="cpu")
    assert img.shape == (SIZE, SIZE + 20, 3) and img.dtype == np.uint8
    assert img.std() > 10


def test_top_view_silhouette_matches_orthographic_projection():
    """A 1 m square seen from the top with the orthographic camera: the camera spans 1.05 x the cloth's
    half size, so the cloth covers a centred square of SIZE / 1.05 pixels."""
    (img,) = render_frames(_flat_cloth_frames(), view="top", size=(SIZE, SIZE), device="cpu")
    mask = _cloth_mask(img)
    side = SIZE / 1.05
    # Anti-aliased edges blend one pixel around the border: allow that ring.
    assert abs(mask.sum() - side * side) <= 4 * side
    ys, xs = np.nonzero(mask)
    assert abs(xs.mean() - (SIZE - 1) / 2) < 1 and abs(ys.mean() - (SIZE - 1) / 2) < 1


def test_sphere_appears_where_it_should():
    """Top view: the sphere (above the cloth) hides a disc of its radius at its projected centre."""
    sphere = Sphere(center=(0.25, 1.0, -0.2), radius=0.15)
    with_sphere = render_frames(_flat_cloth_frames(sphere), view="top", size=(SIZE, SIZE), device="cpu")[0]
    frames = _flat_cloth_frames(sphere)
    frames.sphere_radius[:] = 1e-6  # same camera, sphere too small to see
    without = render_frames(frames, view="top", size=(SIZE, SIZE), device="cpu")[0]
    # Where the cloth was visible and is not any more (its shadow on the cloth stays cloth-coloured).
    hidden = _cloth_mask(without) & ~_cloth_mask(with_sphere)
    # The orthographic camera spans 1.05 x 0.5 m from the centre; +x is right, -z is up in the image.
    scale = SIZE / 2 / (1.05 * 0.5)
    expected_x = SIZE / 2 * (1 + 0.25 / 0.525) - 0.5
    expected_y = SIZE / 2 * (1 - 0.2 / 0.525) - 0.5
    ys, xs = np.nonzero(hidden)
    assert abs(xs.mean() - expected_x) < 1.0 and abs(ys.mean() - expected_y) < 1.0
    # Its area: a disc of the radius, within the anti-aliased rim (15%).
    assert hidden.sum() == pytest.approx(np.pi * (0.15 * scale) ** 2, rel=0.15)


def test_same_input_renders_same_bytes_on_cpu():
    a = render_frames(_flat_cloth_frames(), size=(SIZE, SIZE), device="cpu")[0]
    b = render_frames(_flat_cloth_frames(), size=(SIZE, SIZE), device="cpu")[0]
    assert a.tobytes() == b.tobytes()


def test_render_command_png_and_gif(tmp_path):
    from PIL import Image

    usd = tmp_path / "demo.usda"
    assert (
        run_cli("demo", "--out", str(usd), "--frames", "4", "--device", "cpu", "--quiet", cwd=tmp_path).returncode == 0
    )
    result = run_cli("render", str(usd), "--out", "sheet.png", "--frames", "0:5:2", "--size", "64", "48", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    with Image.open(tmp_path / "sheet.png") as img:
        assert img.size == (2 * 64 + 3 * 4, 2 * 48 + 3 * 4)  # three frames on a 2 x 2 contact sheet
    result = run_cli("render", str(usd), "--out", "anim.gif", "--size", "64", "48", "--camera", "side", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    with Image.open(tmp_path / "anim.gif") as gif:
        # 60 fps is faster than GIF players go (50): every second frame, at 30 a second on average.
        assert gif.n_frames == 3 and gif.size == (64, 48)
        total = 0
        for k in range(gif.n_frames):
            gif.seek(k)
            total += gif.info["duration"]
        assert total == pytest.approx(3 * 2 * 1000 / 60, abs=10)


def test_preview_while_simulating(tmp_path):
    result = run_cli("demo", "--out", "d.usdc", "--frames", "3", "--device", "cpu", "--preview", "p.gif", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    from PIL import Image

    with Image.open(tmp_path / "p.gif") as gif:
        assert gif.n_frames == 2  # frames 0 and 2 of 0-3 at 60 fps


@pytest.mark.parametrize(
    "args, message",
    [
        (["render", "missing.usda", "--out", "o.png"], "input: no such file: 'missing.usda'"),
        (["render", "empty.usda", "--out", "o.png"], "contains no UsdGeom.Mesh to render"),
        (
            ["render", "demo.usda", "--out", "o.png", "--camera", "fisheye"],
            "--camera: must be auto, front, side or top",
        ),
        (["render", "demo.usda", "--out", "o.png", "--frames", "9:2:0"], "frames: '9:2:0' is not START:STOP:STEP"),
        (["render", "demo.usda", "--out", "o.png", "--frames", "50:60"], "selects no frame of the 3 in the file"),
        (["render", "demo.usda", "--out", "o.jpg"], "unsupported image extension '.jpg'"),
        (["render", "demo.usda", "--out", "o.png", "--copy", "2"], "has no batch copy 2"),
    ],
)
def test_bad_render_input_is_one_line_and_exit_2(demo_dir, monkeypatch, capsys, args, message):
    """The render command's bad input, each case in this process (``cli.main``, as the console script calls it):
    one line naming the field and value, exit 2, nothing written. The demo file is written once for all the cases
    (a fresh process for each made this test 14 process starts)."""
    from cloth_warp import cli

    monkeypatch.chdir(demo_dir)
    before = set(os.listdir(demo_dir))
    capsys.readouterr()
    status = cli.main(args)
    err = capsys.readouterr().err
    lines = [line for line in err.strip().splitlines() if not line.startswith("Warp CUDA warning")]
    assert status == 2 and len(lines) == 1 and message in lines[0], err
    assert set(os.listdir(demo_dir)) == before


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    """A folder with a 2-frame demo file and an empty stage (what the bad-input cases read)."""
    from pxr import Usd

    from cloth_warp import cli

    folder = tmp_path_factory.mktemp("render_input")
    Usd.Stage.CreateNew(str(folder / "empty.usda")).Save()
    assert cli.main(["demo", "--out", str(folder / "demo.usda"), "--frames", "2", "--device", "cpu", "--quiet"]) == 0
    return folder


def test_frames_type_is_plain_data():
    f = Frames(triangles=np.zeros((0, 3), np.int32))
    assert f.points == [] and f.fps == 24.0


@pytest.mark.parametrize("view", ["auto", "front", "side"])
@pytest.mark.parametrize("size", [(320, 240), (720, 300), (200, 400)])
def test_perspective_camera_frames_the_box_tightly(view, size):
    """Every corner of the bounds projects inside the image, and the box fills it along one axis (within
    the 5% margin): a long row of batch copies is not left small in the middle."""
    from cloth_warp.render import FOV_DEGREES, make_camera

    lo, hi = np.array([-0.5, 0.0, -0.6]), np.array([4.5, 1.2, 0.5])
    cam = make_camera(view, lo, hi, *size)
    eye, fwd, right, up = (np.array(v, np.float64) for v in (cam.eye, cam.forward, cam.right, cam.up))
    tan_half = np.tan(np.radians(FOV_DEGREES) / 2.0)
    aspect = size[0] / size[1]
    extent = []
    for corner in np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]):
        r = corner - eye
        depth = r @ fwd
        assert depth > 0.0
        extent.append(max(abs(r @ right) / depth / (tan_half * aspect), abs(r @ up) / depth / tan_half))
    assert max(extent) <= 1.0
    assert max(extent) >= 0.9


def test_floor_checker_is_box_filtered():
    """The checker's square wave averaged over a footprint ``w`` equals a dense numerical average (to 2e-3,
    the quadrature's own error with 20,001 points), is the exact wave for a point footprint, and is 0 (the
    mean grey) over whole periods: far squares fade instead of aliasing."""
    import warp as wp
    from cloth_warp.kernels.render import filtered_square_wave

    @wp.kernel
    def evaluate(x: wp.array[float], w: wp.array[float], out: wp.array[float]):
        i = wp.tid()
        out[i] = filtered_square_wave(x[i], w[i])

    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-5, 5, 40), [0.25, -0.25, 0.5, 3.0]]).astype(np.float32)
    w = np.concatenate([rng.uniform(0.01, 3.0, 40), [0.0, 0.0, 1.0, 2.0]]).astype(np.float32)
    out = wp.zeros(len(x), dtype=float, device="cpu")
    wp.launch(
        evaluate, dim=len(x), inputs=[wp.array(x, device="cpu"), wp.array(w, device="cpu")], outputs=[out], device="cpu"
    )
    got = out.numpy()

    def wave(t):
        return np.where(np.floor(t) % 2 == 0, 1.0, -1.0)

    for k in range(len(x)):
        if w[k] == 0.0:
            expected = wave(x[k])
        else:
            expected = wave(np.linspace(x[k] - w[k] / 2, x[k] + w[k] / 2, 20001)).mean()
        assert abs(got[k] - expected) < 2e-3, (x[k], w[k], got[k], expected)
    assert got[-4] == 1.0 and got[-3] == -1.0  # point footprints: the exact wave
    assert got[-2] == pytest.approx(1.0)  # [0, 1]: one even square
    assert got[-1] == pytest.approx(0.0, abs=1e-6)  # a whole period: the mean
