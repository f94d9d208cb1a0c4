"""Packaging: kernels install as cloth_warp.kernels (wheel and editable); import stays light."""

import os
import subprocess
import sys
import zipfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_import_is_light_and_kernels_are_a_subpackage():
    code = "import sys, cloth_warp, cloth_warp.kernels.springs; print('pxr' in sys.modules, 'kernels' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]  # no USD at import, and no top-level `kernels` module


def test_wheel_ships_kernels_inside_the_package(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), ROOT],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for module in ("springs", "integrate", "collide", "linalg"):
        assert f"cloth_warp/kernels/{module}.py" in names
    assert not [n for n in names if n.startswith("kernels/")]


@pytest.mark.parametrize("editable", [False, True])
def test_install_gives_cloth_warp_kernels(tmp_path, editable):
    """A fresh virtual environment installs the checkout both ways. Its dependencies (warp, numpy) come
    from the running environment through a .pth file, so nothing is downloaded."""
    import site
    import sysconfig

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    outer = [sysconfig.get_paths()["purelib"], *site.getsitepackages()]
    with open(os.path.join(purelib, "outer.pth"), "w") as f:
        f.write("\n".join(outer))
    args = [str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index"]
    result = subprocess.run(args + (["-e", ROOT] if editable else [ROOT]), capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    code = "import cloth_warp.kernels.springs as s; print(s.__file__)"
    where = subprocess.run([str(python), "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path).stdout
    expected = os.path.join(ROOT, "kernels") if editable else str(venv)
    assert where.strip().startswith(expected)
