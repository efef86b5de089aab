"""``python -m tiltfusion.reference``: every fast path beside its plain reference."""

from . import compare

for name, diff in compare().items():
    print(f"{name:45s} max |fast - reference| = {diff:.2e} deg")
