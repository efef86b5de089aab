"""``python -m tiltfusion.reference``: every fast path beside its plain reference."""

from . import compare

for name, diff in compare().items():
    unit = "" if name.startswith("Tilt3D") else " deg"  # the 3-D rows name their units (a quaternion has none)
    print(f"{name:45s} max |fast - reference| = {diff:.2e}{unit}")
