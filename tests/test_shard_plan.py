"""The substeps of a sharded batch (cloth_warp.scaleout.plan): chosen once from the solver's analysis of the whole
batch's model and parameters, without a simulator, and the same count, stability line and slow-substeps warning as
the whole batch's Simulator gives."""

import pytest

import cloth_warp as cw
from cloth_warp.model import Model
from cloth_warp.scaleout.plan import batch_substeps
from cloth_warp.solvers import SOLVERS, Solver
from cloth_warp.stability import SLOW_SUBSTEPS, slow_substeps_warning

SOFT = cw.Material(density=0.15, stretch_stiffness=50.0, shear_stiffness=5.0, bending_stiffness=1e-6)


def batch_scene(integrator="verlet", substeps="auto", *, ke=(200.0, 5000.0), vary=None, **simulation):
    """Four copies of a per-spring grid held by a handle that lets go and a soft material grid (bending operator),
    stiffness, damping and mass swept over the copies."""
    handle = cw.Handle(name="grip", vertices=[(0, 5), (5, 5)], release=0.05)
    cloths = [
        cw.Cloth(name="sheet", resolution=(6, 6), size=(1, 1), center=(0, 1, 0), mass=0.2, handles=[handle]),
        cw.Cloth(name="fabric", resolution=(5, 5), size=(0.5, 0.5), center=(0, 1.5, 0), material=SOFT),
    ]
    vary = vary or {
        "cloth.sheet.stretch.ke": {"linspace": list(ke)},
        "cloth.sheet.shear.kd": [0.0, 0.5, 0.1, 0.0],
        "cloth.sheet.mass": [0.2, 0.1, 0.3, 0.2],
        "cloth.fabric.material.damping": [0.0, 0.01, 0.0, 0.02],
    }
    return cw.Scene(
        simulation=cw.Simulation(fps=60, integrator=integrator, substeps=substeps, **simulation),
        cloths=cloths,
        spheres=[cw.Sphere(center=(0, 0.5, 0), radius=0.3)],
        planes=[cw.Plane()],
        batch=cw.Batch(count=4, spacing=(2.0, 0, 0), vary=vary),
    )


def simulator_choice(scene):
    sim = cw.Simulator.from_scene(scene, device="cpu")
    return sim.substeps, sim.stability_summary(), slow_substeps_warning(sim)


@pytest.fixture
def no_simulator(monkeypatch):
    """Makes building a simulator, a solver or a state fail: the batch's analysis needs none of them."""

    def refuse(*args, **kwargs):
        raise AssertionError("the batch's substeps were chosen through a simulator, a solver or a state")

    expected = []

    def choice(scene):
        expected.append(simulator_choice(scene))  # before the patches
        with monkeypatch.context() as patch:
            for cls in (cw.Simulator, Solver, *SOLVERS.values()):
                patch.setattr(cls, "__init__", refuse)
            patch.setattr(Model, "state", refuse)
            return batch_substeps(scene, "cpu")

    choice.expected = expected
    return choice


@pytest.mark.parametrize(
    "integrator, substeps, simulation",
    [
        ("verlet", "auto", {"drag": 0.5}),
        ("verlet", 40, {}),
        ("implicit", "auto", {}),
        ("implicit", 3, {"iterations": 30, "tolerance": 0.01}),
        ("implicit", "auto", {"scheme": "bdf2"}),
    ],
)
def test_batch_substeps_are_the_whole_batch_simulators(no_simulator, integrator, substeps, simulation):
    scene = batch_scene(integrator, substeps, **simulation)
    got = no_simulator(scene)
    assert got == no_simulator.expected[0]
    assert got[1].startswith(f"{got[0]} substeps per frame")
    assert ("implicit" in got[1]) == (integrator == "implicit")
    if substeps != "auto":
        assert got[0] == substeps


def test_the_implicit_batch_follows_its_largest_gravity(no_simulator):
    """The implicit integrator's count is set by accuracy: the swing of the copy with the strongest gravity."""
    vary = {"simulation.gravity": [[0, -9.8, 0], [0, -30.0, 0], [0, -1.0, 0], [0, -9.8, 0]]}
    got = no_simulator(batch_scene("implicit", vary=vary))
    assert got == no_simulator.expected[0]
    assert got[0] > no_simulator(batch_scene("implicit"))[0]


def test_a_slow_batch_gets_the_same_warning(no_simulator):
    """A stiff copy makes auto choose more than SLOW_SUBSTEPS: the warning names the term and the count."""
    got = no_simulator(batch_scene(ke=(200.0, 2e6)))
    assert got == no_simulator.expected[0]
    assert got[0] > SLOW_SUBSTEPS and got[2] is not None and f"chose {got[0]} substeps" in got[2]


def test_an_explicit_count_beyond_the_batch_limit_is_refused_alike():
    """The stiffest copy's limit refuses a count the softest copies would take, with the simulator's message."""
    scene = batch_scene(substeps=4)
    with pytest.raises(cw.StabilityError) as expected:
        cw.Simulator.from_scene(scene, device="cpu")
    with pytest.raises(cw.StabilityError) as got:
        batch_substeps(scene, "cpu")
    assert str(got.value) == str(expected.value)


def test_plan_does_not_import_the_simulator():
    """Layering: the plan of a sharded run depends on the analysis, not on the driver."""
    import ast
    import inspect

    import cloth_warp.scaleout.plan as plan

    names = set()
    for node in ast.walk(ast.parse(inspect.getsource(plan))):
        if isinstance(node, ast.ImportFrom):
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    assert "cloth_warp.simulator" not in names and "simulator" not in names
