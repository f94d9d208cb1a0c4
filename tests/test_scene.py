"""Scene files: the README's example loads; every bad value is one clear error naming field and value."""

import math
import os

import pytest

from cloth_warp import Cloth, Plane, SceneError, Sphere, load_scene
from cloth_warp.scene import scene_from_dict

EXAMPLE = os.path.join(os.path.dirname(__file__), "data", "example.toml")


def test_readme_example_loads():
    scene = load_scene(EXAMPLE)
    assert scene.simulation.fps == 60.0 and scene.simulation.substeps == "auto"
    (cloth,) = scene.cloths
    assert cloth.resolution == (32, 32) and cloth.stretch.ke == 1000.0 and cloth.bend.kd == 0.1
    assert scene.spheres[0].radius == 0.3 and scene.planes[0].normal == (0.0, 1.0, 0.0)
    assert len(scene.all_planes()) == 7


def test_readme_contains_the_example():
    readme = open(os.path.join(os.path.dirname(__file__), "..", "README.md")).read()
    body = "".join(line for line in open(EXAMPLE) if not line.startswith("# The README"))
    assert body.strip() in readme


def _base():
    return {"cloth": [{"name": "sheet"}]}


def _error(data) -> str:
    with pytest.raises(SceneError) as info:
        scene_from_dict(data)
    return str(info.value)


@pytest.mark.parametrize(
    "patch, expected",
    [
        ({"simulation": {"fsp": 60}}, "simulation.fsp: unknown key (did you mean 'fps'?)"),
        ({"cloth": [{"name": "sheet", "mas": 1.0}]}, "cloth[0].mas: unknown key (did you mean 'mass'?)"),
        ({"spheres": []}, "spheres: unknown table (did you mean 'sphere'?)"),
        ({"simulation": {"fps": "fast"}}, "simulation.fps: must be a number, got 'fast'"),
        ({"simulation": {"fps": 0}}, "simulation.fps: must be > 0, got 0"),
        ({"simulation": {"frames": -3}}, "simulation.frames: must be >= 1, got -3"),
        ({"simulation": {"frames": 2.5}}, "simulation.frames: must be an integer, got 2.5"),
        ({"simulation": {"substeps": "many"}}, 'simulation.substeps: must be "auto" or an integer >= 1'),
        ({"simulation": {"drag": -1.0}}, "simulation.drag: must be >= 0, got -1"),
        ({"simulation": {"gravity": [0, math.nan, 0]}}, "simulation.gravity[1]: must be finite, got nan"),
        ({"simulation": {"gravity": [0, 1]}}, "simulation.gravity: must be a list of 3 numbers, got [0, 1]"),
        ({"cloth": [{"resolution": [1, 10]}]}, "cloth[0].resolution[0]: must be >= 2, got 1"),
        ({"cloth": [{"resolution": [100000, 100000]}]}, "GiB; at most 67,108,864 particles"),
        ({"cloth": [{"size": [1.0, -1.0]}]}, "cloth[0].size[1]: must be > 0, got -1"),
        ({"cloth": [{"mass": 0.0}]}, "cloth[0].mass: must be > 0, got 0"),
        ({"cloth": [{"stretch": {"ke": -5.0}}]}, "cloth[0].stretch.ke: must be >= 0, got -5"),
        ({"cloth": [{"shear": {"kd": math.inf}}]}, "cloth[0].shear.kd: must be finite, got inf"),
        ({"cloth": [{"bend": {"k": 1.0}}]}, "cloth[0].bend.k: unknown key (did you mean 'ke'?)"),
        ({"cloth": [{"orientation": "yz"}]}, "cloth[0].orientation: must be one of 'xz', 'xy', got 'yz'"),
        ({"cloth": [{"pin": [[0, 0], [40, 0]]}]}, "cloth[0].pin[1]: grid index [40, 0] is outside the 32 x 32 grid"),
        ({"cloth": [{"pin": "edges"}]}, "cloth[0].pin: must be one of"),
        ({"cloth": [{"name": "a"}, {"name": "a"}]}, "cloth[1].name: 'a' is used by an earlier cloth"),
        ({"cloth": [{"mesh": "missing.usda"}]}, "cloth[0].mesh: no such file: 'missing.usda'"),
        ({"cloth": []}, "cloth: the scene needs at least one [[cloth]]"),
        ({"sphere": [{"radius": -0.1}]}, "sphere[0].radius: must be > 0, got -0.1"),
        ({"sphere": [{"friction": -1}]}, "sphere[0].friction: must be >= 0, got -1"),
        ({"sphere": [{"restitution": 1.5}]}, "sphere[0].restitution: must lie in [0, 1], got 1.5"),
        (
            {"sphere": [{"keyframes": [[1.0, [0, 0, 0]], [0.5, [1, 0, 0]]]}]},
            "sphere[0].keyframes[1][0]: times must increase strictly, got 0.5 after 1",
        ),
        ({"plane": [{"normal": [0, 0, 0]}]}, "plane[0].normal: must not be zero, got [0.0, 0.0, 0.0]"),
        ({"plane": {"normal": [0, 1, 0]}}, "plane: must be an array of tables: write [[plane]], not [plane]"),
        (
            {"box": {"min": [0, 0, 0], "max": [1, 0, 1]}},
            "box.max: must exceed min on every axis; axis y: min 0 >= max 0",
        ),
    ],
)
def test_bad_values_name_field_and_value(patch, expected):
    data = _base()
    for key, value in patch.items():
        if key == "cloth":
            value = [dict({"name": f"c{i}"}, **c) for i, c in enumerate(value)] if value else value
        data[key] = value
    assert expected in _error(data)


def test_file_errors(tmp_path):
    with pytest.raises(SceneError, match="scene file not found"):
        load_scene(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[simulation]\nfps = 60\nframes = = 3\n")
    with pytest.raises(SceneError, match=r"TOML syntax error: .*line 3"):
        load_scene(bad)
    folder = tmp_path / "dir.toml"
    folder.mkdir()
    with pytest.raises(SceneError, match="cannot read scene file"):
        load_scene(folder)


def test_python_api_validates_too():
    with pytest.raises(SceneError, match="radius: must be > 0, got -1"):
        Sphere(radius=-1)
    with pytest.raises(SceneError, match="normal: must not be zero"):
        Plane(normal=(0, 0, 0))
    with pytest.raises(SceneError, match="mass: must be > 0"):
        Cloth(mass=-2)
    assert Plane(normal=(0, 2, 0)).normal == (0.0, 1.0, 0.0)
