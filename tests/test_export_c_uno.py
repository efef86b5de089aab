"""The MPU-6050 single-axis sketch (export-c's tiltfusion_tilt_mpu6050.ino): it builds for
an 8-bit Uno (ATmega328P) with avr-gcc and fits its 2 kB of RAM and 32 kB of flash, and
on the PC (a stub of the Arduino API playing an MPU-6050 held at a tilt) it finds that
tilt and the gyro's bias, and its output streams (`stream --axis y`)."""

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tiltfusion import KalmanParams, get_profile
from tiltfusion.export.c import export_c
from tiltfusion.io.protocol import BinaryParser, CsvParser, ImuFrame

AVR_GCC, AVR_GXX, AVR_SIZE = shutil.which("avr-gcc"), shutil.which("avr-g++"), shutil.which("avr-size")
GCC, GXX = shutil.which("gcc"), shutil.which("g++")
STUB = Path(__file__).parent / "data" / "arduino_mpu_stub.h"
SKETCH = "examples/tiltfusion_tilt_mpu6050/tiltfusion_tilt_mpu6050.ino"
UNO_RAM, UNO_FLASH = 2048, 32256  # bytes; flash less the 512-byte bootloader
#: what the Arduino core adds beyond the stub (its timer, interrupt and object state) and
#: the deepest stack (loop, the filter step, atan2f; measured with -fstack-usage: < 150 B)
CORE_AND_STACK_RAM = 400
CORE_FLASH = 2500


def _export(tmp_path, **kw):
    export_c(tmp_path, KalmanParams(), get_profile("paper"), filters=("tilt",), **kw)
    shutil.copy(STUB, tmp_path / "Arduino.h")
    (tmp_path / "Wire.h").write_text('#include "Arduino.h"\n')
    (tmp_path / "main.cpp").write_text(f'#include "Arduino.h"\n#include "{SKETCH}"\n'
                                       "int main() { setup(); for (long i = 0; i < LOOPS; i++) loop(); return 0; }\n")


def _need_avr():
    if AVR_GCC is None or AVR_GXX is None or AVR_SIZE is None:
        if os.environ.get("CI"):
            pytest.fail("avr-gcc is needed under CI (apt-get install gcc-avr avr-libc)")
        pytest.skip("avr-gcc absent (apt-get install gcc-avr avr-libc)")


@pytest.mark.parametrize("binary", [0, 1])
def test_uno_build_fits_an_atmega328p(tmp_path, binary):
    _need_avr()
    _export(tmp_path)
    mcu = ["-mmcu=atmega328p", "-Os", "-ffunction-sections", "-fdata-sections"]
    objs = []
    for c in ("tf_tilt.c", "tf_frame.c"):
        o = tmp_path / (c + ".o")
        subprocess.run([AVR_GCC, *mcu, "-std=c99", "-Wall", "-Wextra", "-Werror", "-c", str(tmp_path / c), "-o", str(o)],
                       check=True, capture_output=True, text=True)
        objs.append(str(o))
    elf = tmp_path / "uno.elf"
    subprocess.run([AVR_GXX, *mcu, "-std=gnu++11", "-Wall", "-Wextra", "-Werror", "-DLOOPS=1",
                    f"-DSEND_BINARY={binary}", f"-I{tmp_path}", str(tmp_path / "main.cpp"), *objs,
                    "-Wl,--gc-sections", "-o", str(elf)], check=True, capture_output=True, text=True)
    sizes = {}
    for line in subprocess.run([AVR_SIZE, "-A", str(elf)], check=True, capture_output=True, text=True).stdout.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith("."):
            sizes[parts[0]] = int(parts[1])
    ram = sizes[".data"] + sizes.get(".bss", 0)
    flash = sizes[".text"] + sizes[".data"]
    print(f"ATmega328P, SEND_BINARY={binary}: static RAM {ram} B, flash {flash} B")
    assert ram + CORE_AND_STACK_RAM <= UNO_RAM // 2, sizes  # half the Uno's RAM left for the user's code
    assert flash + CORE_FLASH <= UNO_FLASH // 2, sizes


@pytest.mark.skipif(GCC is None or GXX is None, reason="needs gcc and g++")
@pytest.mark.parametrize("binary", [0, 1])
def test_uno_sketch_finds_the_tilt_and_streams(tmp_path, binary):
    """60,000 loops of 1 ms, a sample every 10 ms (the first at once): 6000 samples, micros()
    wrapping on the way (an unsigned 32-bit difference, as on the board: a host whose unsigned
    long is 64-bit once took an extra sample there, with a step of 1.8e13 s). The
    stub plays an MPU-6050 held at 10 deg about y with a gyro bias of 1.5 deg/s (in
    whole counts: 98/65.5): the sketch's angle converges to the tilt and its drift to the
    bias; its output decodes as 6-axis frames (CSV lines or binary)."""
    _export(tmp_path)
    subprocess.run([GCC, "-std=c99", "-O2", "-c", str(tmp_path / "tf_tilt.c"), "-o", str(tmp_path / "t.o")], check=True)
    subprocess.run([GCC, "-std=c99", "-O2", "-c", str(tmp_path / "tf_frame.c"), "-o", str(tmp_path / "f.o")], check=True)
    subprocess.run([GXX, "-std=c++11", "-Wall", "-Wextra", "-Werror", "-DLOOPS=60000", f"-DSEND_BINARY={binary}",
                    f"-I{tmp_path}", str(tmp_path / "main.cpp"), str(tmp_path / "t.o"), str(tmp_path / "f.o"),
                    "-lm", "-o", str(tmp_path / "sketch")], check=True, capture_output=True, text=True)
    data = subprocess.run([str(tmp_path / "sketch")], capture_output=True, check=True).stdout
    parser = BinaryParser() if binary else CsvParser()
    frames = parser.feed(data)
    assert len(frames) == 6000 and all(isinstance(f, ImuFrame) for f in frames) and parser.stats.garbled == 0
    acc = np.array([f.acc for f in frames])
    incl = np.degrees(np.arctan2(-acc[:, 0], acc[:, 2]))
    assert np.allclose(incl, 10.0, atol=0.01)
    assert np.allclose([f.gyro[1] for f in frames], 98 / 65.5, atol=1e-3)
    if not binary:
        rows = data.decode().splitlines()
        assert rows[0] == "t,gx,gy,gz,ax,ay,az,angle,rate,drift"
        last = [float(v) for v in rows[-1].split(",")]
        angle, rate, drift = last[7:10]
        assert abs(angle - 10.0) < 0.05 and abs(drift - 98 / 65.5) < 0.05 and abs(rate) < 0.05


def test_export_refuses_a_bad_axis(tmp_path):
    from tiltfusion.errors import ParameterError

    with pytest.raises(ParameterError, match="up"):
        export_c(tmp_path, KalmanParams(), get_profile("paper"), filters=("tilt",), axis="z", up="z")
    assert not any(tmp_path.iterdir())
