"""The choices of the FRF experiment (:mod:`nanoscan.ident.experiment`), importable without it.

The command line lists them when it registers ``measure-frf``; the experiment itself brings
the simulator, scipy.signal and python-control (about 1 s), which ``nanoscan identify`` does
not need.
"""

#: How the inputs are excited: one input at a time (the record split in two halves), or both
#: at once with independent signals.
EXCITE = ("one-at-a-time", "both")
#: The excitation signal: band-limited random noise (the paper's, Sec. 4) or a random-phase multisine.
SIGNALS = ("random", "multisine")
