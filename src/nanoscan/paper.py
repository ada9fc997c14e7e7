"""The paper's printed models, weights and results, verbatim.

Yong, Liu & Moheimani, "H-infinity control for reducing cross-coupling in a
compliant XY nanopositioning stage" (``shared/seed``). Every function returns a
continuous-time python-control ``TransferFunction`` in seconds and rad/s,
exactly as printed. Nothing here is fitted or derived.
"""
from __future__ import annotations

import control as ct


def gxx():
    """Return Eq. (2): the 2nd-order X design model, u_x [V] -> v_x [V]."""
    return ct.tf([1.563, -3.623e4, 4.851e8], [1.0, 340.4, 2.84e8])


def gyy():
    """Return Eq. (3): the 2nd-order Y design model, u_y [V] -> v_y [V]."""
    return ct.tf([-1.492, 3.459e4, -4.632e8], [1.0, 344.3, 2.905e8])


def w_bpx():
    """Return Eq. (4): the band-pass weight on the X loop's cross-coupling disturbance."""
    return ct.tf([52464.6, 0.0], [1.0, 848.2, 2.878e8]) * ct.tf(
        [1.0, 2133.0, 5.54e8], [1.0, 8796.0, 1.934e9]
    )


def w_bpy():
    """Return Eq. (5): the band-pass weight on the Y loop's cross-coupling disturbance."""
    return ct.tf([48757.6, 0.0], [1.0, 678.6, 2.878e8]) * ct.tf(
        [1.0, 2938.0, 7.461e8], [1.0, 8796.0, 1.934e9]
    )


def w_p():
    """Return Eq. (6): the performance weight, the same for both axes."""
    return ct.tf([0.3162, 6283.0], [1.0, 19.87])


#: Table 1 of the paper: RMS error (nm) over 90 % of the scan range.
TABLE1_OPEN_LOOP_NM = {40: 7.7, 60: 11.9, 100: 27.8}
TABLE1_CLOSED_LOOP_NM = {40: 5.0, 60: 5.1, 100: 5.4}

#: Sec. 3 and 4 of the paper.
SAMPLE_RATE_HZ = 40_000.0          # Sec. 3, dSPACE sampling frequency
SENSOR_GAIN_M_PER_V = 2.5e-6       # Sec. 3, ADE 8810 static gain
MODES_HZ = (2.7e3, 6.0e3, 7.6e3)   # Sec. 4, measured resonances
SCAN_RANGE_M = 10e-6               # Sec. 4/6, 10 um x 10 um raster
SCAN_LINES = 256                   # Sec. 4, 39 nm between lines
SCAN_RATES_HZ = (40.0, 60.0, 100.0)  # Sec. 4/6
AMPLIFIER_GAIN = {"x": 20.0, "y": -20.0}  # Sec. 3: charge amplifier "equivalent voltage gain of 20"; voltage amplifier -20
ACTUATOR_RANGE_V = (0.0, 100.0)    # Sec. 3: "operate over a voltage range of 0 to 100V"
ACTUATOR_BIAS_V = 40.0             # Sec. 4: "These actuators are biased at 40V"
TRAVEL_M = 25e-6                   # Sec. 3: "a maximum stage motion of 25 um at each axis"
