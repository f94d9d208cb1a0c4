import sys; sys.path.insert(0, "tests/physics"); sys.path.insert(0, "tests")
from test_implicit import _stiff_cloth
print(sys.argv[1], [round(_stiff_cloth("implicit", sphere=True, frames=270, substeps=1, iterations=cap)[0] * 1e3, 3) for cap in (30, 100, 1000)], flush=True)
