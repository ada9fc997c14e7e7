"""Old name of ``nanoscan.experiments.reproduce`` (the pipeline behind ``nanoscan reproduce``).

``import nanoscan.experiments.paper`` gives that very module (not a copy), so code that
patches ``paper.STEPS`` still patches the pipeline. The paper's equations are ``nanoscan.paper``.
"""
import sys

from nanoscan.experiments import reproduce as _reproduce

sys.modules[__name__] = _reproduce
