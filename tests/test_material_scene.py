"""Material cloths from scene to simulator: TOML loading, clear errors, the CLI's exit 2, the built masses and
springs, live changes (``Simulator.set``), batch ``vary`` of material values, and refused changes rolled back."""

import os

import numpy as np
import pytest
from helpers import run_cli

from cloth_warp import Cloth, Scene, SceneError, Simulator, Springs
from cloth_warp.builder import ModelBuilder
from cloth_warp.errors import StabilityError
from cloth_warp.material import PRESETS, Material
from cloth_warp.scene import load_scene, scene_from_dict

FIELDS = ("density", "stretch_stiffness", "shear_stiffness", "bending_stiffness")


def _load(tmp_path, text):
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return load_scene(path)


def _material_cloth(name="sheet", n=(8, 8), size=(0.5, 0.5), pin="top-corners", **material):
    return Cloth(name=name, resolution=n, size=size, center=(0.0, 1.0, 0.0), pin=pin, material=Material(**material))


def _sim(cloths, *, worlds=1, **kwargs):
    return Simulator.from_scene(Scene(cloths=list(cloths)), device="cpu", worlds=worlds, **kwargs)


# ----------------------------------------------------------------------------------------------------
# 1. TOML.


def test_toml_material_table_loads_every_field(tmp_path):
    scene = _load(
        tmp_path,
        """
[[cloth]]
name = "sheet"
resolution = [4, 4]
[cloth.material]
density = 0.2
stretch_stiffness = 5000.0
shear_stiffness = 40.0
bending_stiffness = 3e-6
damping = 0.002
""",
    )
    m = scene.cloths[0].material
    assert isinstance(m, Material)
    assert m.preset is None
    assert (m.density, m.stretch_stiffness, m.shear_stiffness, m.bending_stiffness, m.damping) == (
        0.2,
        5000.0,
        40.0,
        3e-6,
        0.002,
    )
    assert scene.cloths[0].mass is None and scene.cloths[0].stretch is None and scene.cloths[0].bend is None


def test_toml_preset_name_loads_the_preset_values(tmp_path):
    scene = _load(tmp_path, '[[cloth]]\nname = "sheet"\nmaterial = "cotton"\n')
    m = scene.cloths[0].material
    assert isinstance(m, Material) and m.preset == "cotton"
    assert tuple(getattr(m, f) for f in FIELDS) == PRESETS["cotton"]
    assert m.damping == 0.0


def test_toml_preset_with_one_override_changes_only_that_field(tmp_path):
    scene = _load(tmp_path, '[[cloth]]\nname = "sheet"\nmaterial = { preset = "cotton", bending_stiffness = 1e-5 }\n')
    m = scene.cloths[0].material
    density, stretch, shear, _ = PRESETS["cotton"]
    assert m.preset == "cotton"
    assert (m.density, m.stretch_stiffness, m.shear_stiffness) == (density, stretch, shear)
    assert m.bending_stiffness == 1e-5 != PRESETS["cotton"][3]


# ----------------------------------------------------------------------------------------------------
# 2. Errors name the field path.


def _cloth_error(**cloth):
    return {"cloth": [{"name": "sheet", **cloth}]}


@pytest.mark.parametrize(
    "cloth, pattern",
    [
        (
            {"material": "cotton", "mass": 0.1},
            r"^cloth\[0\]\.material: give either a material or mass \(the per-spring model\), not both$",
        ),
        (
            {"material": "cotton", "stretch": {"ke": 10.0}, "bend": {"ke": 1.0}},
            r"^cloth\[0\]\.material: give either a material or stretch, bend \(the per-spring model\), not both$",
        ),
        (
            {"material": "cotton", "mass": 0.1, "shear": {"ke": 1.0}},
            r"^cloth\[0\]\.material: give either a material or mass, shear \(the per-spring model\)",
        ),
        (
            {"material": {"preset": "cottn"}},
            r"^cloth\[0\]\.material\.preset: unknown fabric 'cottn'; presets: cotton, cotton_suiting, jersey, "
            r"polyester, wool, denim, silk$",
        ),
        (  # every missing value at once, not one a run
            {"material": {"preset": "denim"}},
            r"^cloth\[0\]\.material: missing stretch_stiffness, shear_stiffness: preset 'denim' has no published "
            r"value for them; give them explicitly$",
        ),
        (
            {"material": "silk"},
            r"^cloth\[0\]\.material: missing stretch_stiffness, shear_stiffness, bending_stiffness: preset 'silk' "
            r"has no published value for them; give them explicitly$",
        ),
        (
            {"material": {"preset": "denim", "shear_stiffness": 50.0}},
            r"^cloth\[0\]\.material\.stretch_stiffness: missing: preset 'denim' has no published value for it; "
            r"give stretch_stiffness explicitly$",
        ),
        (
            {"material": {"preset": "denim", "stretch_stiffness": 5000.0}},
            r"^cloth\[0\]\.material\.shear_stiffness: missing: preset 'denim' has no published value",
        ),
        (
            {"material": {"density": 0.1, "stretch_stiffness": 100.0, "shear_stiffness": 10.0}},
            r"^cloth\[0\]\.material\.bending_stiffness: missing: it is required; give bending_stiffness explicitly$",
        ),
        (
            {"material": {"preset": "cotton", "bend_stiffness": 1e-5}},
            r"^cloth\[0\]\.material\.bend_stiffness: unknown key \(did you mean 'bending_stiffness'\?\)$",
        ),
        (
            {"material": {"preset": "cotton", "densty": 0.1}},
            r"^cloth\[0\]\.material\.densty: unknown key \(did you mean 'density'\?\)$",
        ),
        (
            {"material": {"preset": "cotton", "density": 0}},
            r"^cloth\[0\]\.material\.density: must be a number > 0, got 0$",
        ),
        (
            {"material": {"preset": "cotton", "bending_stiffness": -1e-6}},
            r"^cloth\[0\]\.material\.bending_stiffness: must be a number > 0, got -1e-06$",
        ),
        (
            {"material": {"preset": "cotton", "stretch_stiffness": "stiff"}},
            r"^cloth\[0\]\.material\.stretch_stiffness: must be a number > 0, got 'stiff'$",
        ),
        (
            {"material": {"preset": "cotton", "shear_stiffness": True}},
            r"^cloth\[0\]\.material\.shear_stiffness: must be a number > 0, got True$",
        ),
        (
            {"material": {"preset": "cotton", "density": float("nan")}},
            r"^cloth\[0\]\.material\.density: must be a number > 0, got nan$",
        ),
        (
            {"material": {"preset": "cotton", "damping": -0.1}},
            r"^cloth\[0\]\.material\.damping: must be a finite number >= 0, got -0\.1$",
        ),
        (
            {"material": {"preset": "cotton", "damping": "some"}},
            r"^cloth\[0\]\.material\.damping: must be a finite number >= 0, got 'some'$",
        ),
        (
            {
                "material": {
                    "density": 0.1,
                    "stretch_stiffness": 50.0,
                    "shear_stiffness": 80.0,
                    "bending_stiffness": 1e-6,
                }
            },
            r"^cloth\[0\]\.material\.shear_stiffness: 80 N/m exceeds stretch_stiffness 50 N/m: a grid of springs "
            r"cannot have more shear than tensile stiffness$",
        ),
        (
            {"material": 5},
            r"^cloth\[0\]\.material: must be a preset name, a table or a Material, got 5$",
        ),
    ],
)
def test_material_errors_name_the_field(cloth, pattern):
    with pytest.raises(SceneError, match=pattern):
        scene_from_dict(_cloth_error(**cloth))


def test_second_cloth_error_names_its_index():
    data = {"cloth": [{"name": "a", "material": "cotton"}, {"name": "b", "material": {"preset": "silk"}}]}
    with pytest.raises(SceneError, match=r"^cloth\[1\]\.material: missing stretch_stiffness, .*: preset 'silk'"):
        scene_from_dict(data)


@pytest.mark.parametrize(
    "preset, pattern",
    [
        # ``material = "NAME"`` should report under ``cloth[0].material`` just as the table form does.
        ("cottn", r"^cloth\[0\]\.material\.preset: unknown fabric 'cottn'; presets: cotton, cotton_suiting, "),
        ("denim", r"^cloth\[0\]\.material: missing stretch_stiffness, shear_stiffness: preset 'denim' has no "),
    ],
)
def test_preset_name_string_errors_are_under_material(preset, pattern):
    with pytest.raises(SceneError, match=pattern):
        scene_from_dict(_cloth_error(material=preset))


def test_infinite_damping_is_refused():
    # The damping time must be a finite number, like every other field.
    with pytest.raises(SceneError, match=r"^cloth\[0\]\.material\.damping: must be"):
        scene_from_dict(_cloth_error(material={"preset": "cotton", "damping": float("inf")}))


# ----------------------------------------------------------------------------------------------------
# 3. The command line.


@pytest.mark.parametrize(
    "material, message",
    [
        (
            'material = { preset = "cotton", bending_stiffness = -1.0 }',
            "cloth-warp: error: cloth[0].material.bending_stiffness: must be a number > 0, got -1.0",
        ),
        (
            'material = { preset = "denim" }',
            "cloth-warp: error: cloth[0].material: missing stretch_stiffness, shear_stiffness: preset 'denim' has no",
        ),
        (
            'material = "cotton"\nmass = 0.3',
            "cloth-warp: error: cloth[0].material: give either a material or mass (the per-spring model), not both",
        ),
    ],
)
def test_cli_bad_material_exits_2_with_one_line(tmp_path, material, message):
    (tmp_path / "bad.toml").write_text(
        f'[simulation]\nframes = 2\n[[cloth]]\nname = "sheet"\nresolution = [4, 4]\n{material}\n'
    )
    result = run_cli("run", "bad.toml", "--out", "out.usda", "--device", "cpu", "--quiet", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    # Warp itself warns once on stderr when a machine has no CUDA driver; that line is not ours.
    lines = [line for line in result.stderr.strip().splitlines() if not line.startswith("Warp CUDA warning")]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("cloth-warp: error: ") and lines[0].startswith(message)
    assert "Traceback" not in result.stderr
    assert sorted(os.listdir(tmp_path)) == ["bad.toml"]  # no output file


# ----------------------------------------------------------------------------------------------------
# 4. The built model.


def _expected_lumped_masses(vertices, triangles, density):
    """Each triangle's density * area, a third to each of its vertices (computed here, not by the package)."""
    v = np.asarray(vertices, np.float64)
    masses = np.zeros(len(v))
    for a, b, c in np.asarray(triangles):
        area = 0.5 * np.linalg.norm(np.cross(v[b] - v[a], v[c] - v[a]))
        for k in (a, b, c):
            masses[k] += density * area / 3.0
    return masses


@pytest.mark.parametrize("orientation", ["xz", "xy"])
def test_material_grid_masses_are_area_lumped(orientation):
    n0, n1, width, height, density = 7, 5, 0.6, 0.4, 0.137
    cloth = Cloth(
        name="sheet",
        resolution=(n0, n1),
        size=(width, height),
        orientation=orientation,
        material=Material(preset="cotton", density=density),
    )
    builder = ModelBuilder()
    builder.add_cloth(cloth)
    model = builder.finalize("cpu")
    info = model.cloths[0]

    assert info.mass == pytest.approx(density * width * height, rel=1e-9)
    sim = Simulator(model, method="serial")
    assert sim.control.cloth_mass[0, 0] == pytest.approx(density * width * height, rel=1e-9)

    # The triangles tile the rectangle: (n0 - 1)(n1 - 1) cells of two equal triangles each.
    hx, hy = width / (n0 - 1), height / (n1 - 1)
    assert info.triangles.shape == (2 * (n0 - 1) * (n1 - 1), 3)
    q = model.initial_q.astype(np.float64)
    expected = _expected_lumped_masses(q, info.triangles, density)
    assert expected.sum() == pytest.approx(density * width * height, rel=1e-5)  # float32 positions
    masses = 1.0 / model.default_inv_mass.astype(np.float64)
    np.testing.assert_allclose(masses, expected, rtol=2e-6)

    # Closed form: interior rho h^2 (six triangles of area h^2/2, a third each), edge half of it; the corners on
    # the cells' diagonal get two triangles (1/3), the other two corners one (1/6).
    grid = masses.reshape(n1, n0) / (density * hx * hy)
    np.testing.assert_allclose(grid[1:-1, 1:-1], 1.0, rtol=2e-6)
    for edge in (grid[0, 1:-1], grid[-1, 1:-1], grid[1:-1, 0], grid[1:-1, -1]):
        np.testing.assert_allclose(edge, 0.5, rtol=2e-6)
    corners = {(0, 0): grid[0, 0], (1, 0): grid[0, -1], (0, 1): grid[-1, 0], (1, 1): grid[-1, -1]}
    np.testing.assert_allclose(sorted(corners.values()), [1 / 6, 1 / 6, 1 / 3, 1 / 3], rtol=2e-6)
    heavy = [k for k, m in corners.items() if m > 0.25]
    assert heavy in ([(0, 0), (1, 1)], [(1, 0), (0, 1)])  # diagonally opposite


def test_material_grid_has_no_bend_springs_and_the_grid_layout():
    n0, n1 = 6, 5
    material = Material(preset="cotton")
    sim = Simulator(
        ModelBuilder.from_scene(Scene(cloths=[_material_cloth(n=(n0, n1), preset="cotton")])).finalize("cpu"),
        method="serial",
    )
    model = sim.model
    structural = n1 * (n0 - 1) + n0 * (n1 - 1)
    shear = 2 * (n0 - 1) * (n1 - 1)
    assert model.spring_count == structural + shear == 89
    assert model.grid is not None and model.grid.bend_springs is False
    assert sim.solver.layout == "grid"
    # Grid springs: stretch S - G, shear G, the bend slot empty; bending goes through B.
    np.testing.assert_allclose(
        sim.control.material_ke_host,
        [material.stretch_stiffness - material.shear_stiffness, material.shear_stiffness, 0.0],
        rtol=1e-6,
    )
    np.testing.assert_allclose(sim.control.bend_ke_host, [material.bending_stiffness], rtol=1e-6)

    # The same grid in the per-spring model has the bend springs on top.
    per_spring = ModelBuilder.from_scene(Scene(cloths=[Cloth(name="sheet", resolution=(n0, n1))])).finalize("cpu")
    assert per_spring.spring_count == structural + shear + n1 * (n0 - 2) + n0 * (n1 - 2)


# ----------------------------------------------------------------------------------------------------
# 5. Live and batch parameters.


def test_set_bending_stiffness_all_worlds_and_one_world():
    sim = _sim(
        [
            _material_cloth("sheet", n=(4, 4), preset="cotton", damping=2e-3),
            _material_cloth("other", n=(4, 4), preset="wool", damping=1e-3),
        ],
        worlds=2,
    )
    c = sim.control
    wool = PRESETS["wool"][3]
    cotton = PRESETS["cotton"][3]
    np.testing.assert_array_equal(c.bend_ke_host, np.float32([cotton, wool, cotton, wool]))

    sim.set("cloth.sheet.material.bending_stiffness", 4e-5)
    np.testing.assert_array_equal(c.bend_ke_host, np.float32([4e-5, wool, 4e-5, wool]))
    np.testing.assert_allclose(c.bend_kd_host, [2e-3 * 4e-5, 1e-3 * wool, 2e-3 * 4e-5, 1e-3 * wool], rtol=1e-6)
    assert c.materials[0][0].bending_stiffness == c.materials[1][0].bending_stiffness == 4e-5

    sim.set("cloth.sheet.material.bending_stiffness", 9e-5, world=1)
    np.testing.assert_array_equal(c.bend_ke_host, np.float32([4e-5, wool, 9e-5, wool]))
    np.testing.assert_allclose(c.bend_kd_host, [2e-3 * 4e-5, 1e-3 * wool, 2e-3 * 9e-5, 1e-3 * wool], rtol=1e-6)
    assert (c.materials[0][0].bending_stiffness, c.materials[1][0].bending_stiffness) == (4e-5, 9e-5)
    # The device arrays follow the host mirror.
    np.testing.assert_array_equal(c.params.bend_ke.numpy(), c.bend_ke_host)
    np.testing.assert_array_equal(c.params.bend_kd.numpy(), c.bend_kd_host)


@pytest.mark.parametrize(
    "path, value",
    [
        ("cloth.sheet.material.bending_stiffness", 50.0),
        ("cloth.sheet.material.stretch_stiffness", 1e5),
        ("cloth.sheet.material.density", PRESETS["cotton"][0] / 8),
    ],
)
def test_auto_substeps_follow_a_material_change(path, value):
    sim = _sim([_material_cloth(preset="cotton")])
    before = sim.substeps
    changed = Material(preset="cotton", **{path.rsplit(".", 1)[1]: value})
    fresh = _sim([_material_cloth(**vars(changed))])
    assert fresh.substeps > 1.5 * before  # the change really moves the stability limit
    sim.set(path, value)
    assert sim.substeps == fresh.substeps


def test_set_density_halves_free_inverse_masses():
    density = PRESETS["cotton"][0]
    sim = _sim([_material_cloth(preset="cotton")], worlds=2)
    before = sim.control.inv_mass_host.copy()
    pinned = before == 0.0
    assert pinned.sum() == 4  # top corners of two worlds
    sim.set("cloth.sheet.material.density", 2 * density)
    after = sim.control.inv_mass_host
    np.testing.assert_array_equal(after[~pinned], before[~pinned] / np.float32(2))
    assert np.all(after[pinned] == 0.0)
    np.testing.assert_allclose(sim.control.cloth_mass, 2 * density * 0.25, rtol=1e-9)
    assert sim.control.materials[0][0].density == 2 * density
    np.testing.assert_array_equal(sim.control.params.inv_mass.numpy(), after)


def test_per_spring_paths_refused_on_material_cloth_and_back():
    sim = _sim(
        [
            _material_cloth("sheet", n=(4, 4), preset="cotton"),
            Cloth(name="flag", resolution=(4, 4), center=(2.0, 1.0, 0.0), stretch=Springs(ke=100.0, kd=0.1)),
        ]
    )
    ke = sim.control.material_ke_host.copy()
    with pytest.raises(SceneError, match=r"cloth 'sheet' is made of a material: change cloth\.sheet\.material\.\*"):
        sim.set("cloth.sheet.stretch.ke", 10.0)
    with pytest.raises(SceneError, match=r"cloth 'flag' has no material: it uses the per-spring model"):
        sim.set("cloth.flag.material.bending_stiffness", 1e-5)
    np.testing.assert_array_equal(sim.control.material_ke_host, ke)
    # The per-spring cloth's own paths still work.
    sim.set("cloth.flag.stretch.ke", 50.0)
    assert sim.control.material_ke_host[sim.model.material_index("flag", "stretch")] == 50.0


BATCH_SCENE = """
[simulation]
frames = 5
[[cloth]]
name = "sheet"
resolution = [6, 6]
size = [0.5, 0.5]
pin = "top-corners"
material = "cotton"
[batch]
count = 3
[batch.vary]
"cloth.sheet.material.bending_stiffness" = [2e-6, 1e-3, 2e-6]
"""


def test_batch_vary_bending_stiffness(tmp_path):
    scene = _load(tmp_path, BATCH_SCENE)
    assert scene.batch.vary["cloth.sheet.material.bending_stiffness"] == [2e-6, 1e-3, 2e-6]
    sim = Simulator.from_scene(scene, device="cpu")
    assert sim.model.world_count == 3
    np.testing.assert_array_equal(sim.control.bend_ke_host, np.float32([2e-6, 1e-3, 2e-6]))
    assert [w[0].bending_stiffness for w in sim.control.materials] == [2e-6, 1e-3, 2e-6]
    sim.step(5)
    q = sim.positions("sheet")
    assert q.shape == (3, 36, 3)
    assert np.abs(q[0] - sim.model.initial_q[:36]).max() > 1e-3  # it fell
    assert np.array_equal(q[0], q[2])  # the same B: bitwise the same
    assert np.abs(q[1] - q[0]).max() > 1e-4  # another B: another shape


def test_batch_vary_bad_material_value_names_the_copy():
    data = {
        "cloth": [{"name": "sheet", "resolution": [4, 4], "material": "cotton"}],
        "batch": {"count": 2, "vary": {"cloth.sheet.material.density": [0.1, -0.2]}},
    }
    with pytest.raises(
        SceneError, match=r"^batch\.vary\.'cloth\.sheet\.material\.density'\[1\]: must be > 0, got -0\.2$"
    ):
        scene_from_dict(data)


# ----------------------------------------------------------------------------------------------------
# 6. A refused change leaves everything as it was.


def _stiff_refusal_setup():
    sim = _sim([_material_cloth(preset="cotton", damping=1e-4)], substeps=200)
    c = sim.control
    return sim, (c.bend_ke_host.copy(), c.bend_kd_host.copy(), c.material_ke_host.copy(), c.materials[0][0])


def _assert_unchanged(sim, saved):
    bend_ke, bend_kd, ke, material = saved
    c = sim.control
    np.testing.assert_array_equal(c.bend_ke_host, bend_ke)
    np.testing.assert_array_equal(c.bend_kd_host, bend_kd)
    np.testing.assert_array_equal(c.material_ke_host, ke)
    np.testing.assert_array_equal(c.params.bend_ke.numpy(), bend_ke)
    np.testing.assert_array_equal(c.params.bend_kd.numpy(), bend_kd)
    assert c.materials[0][0] == material and c.materials[0][0].bending_stiffness == PRESETS["cotton"][3]
    assert sim.substeps == 200


def test_refused_bending_change_leaves_control_unchanged():
    sim, saved = _stiff_refusal_setup()
    with pytest.raises(StabilityError, match="beyond the explicit stability limit"):
        sim.set("cloth.sheet.material.bending_stiffness", 100.0)
    _assert_unchanged(sim, saved)


def test_refused_bending_change_with_drag_leaves_control_unchanged():
    # The same refusal when the stability analysis is triggered by a drag change in the same call.
    sim, saved = _stiff_refusal_setup()
    with pytest.raises(StabilityError, match="beyond the explicit stability limit"):
        sim.set_many({"cloth.sheet.material.bending_stiffness": 100.0, "simulation.drag": 0.0})
    _assert_unchanged(sim, saved)
    sim.step(1)  # and it still runs
    assert np.isfinite(sim.positions()).all()


def test_presets_are_the_documented_measurements():
    """cloth_warp's presets are exactly the values docs/fabric_data.md gives with their sources (its candidate
    dict): a preset changed in one place and not the other fails here."""
    import os

    from cloth_warp.material import PRESETS

    doc = open(os.path.join(os.path.dirname(__file__), "..", "docs", "fabric_data.md"), encoding="utf-8").read()
    start = doc.index("FABRIC_SOURCES = {")
    namespace: dict = {}
    exec(doc[start : doc.index("```", start)], namespace)  # the doc's own code block: plain dict literals
    keys = ("areal_density", "tensile_stiffness", "shear_stiffness", "bending_rigidity")
    documented = {
        name: tuple(None if entry.get(k) is None else entry[k]["value"] for k in keys)
        for name, entry in namespace["FABRIC_PRESETS"].items()
    }
    assert documented == PRESETS
