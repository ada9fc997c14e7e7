"""Old home of the ``nanoscan.controller/1`` format; it lives in ``nanoscan.formats.controller_json`` now.

``nanoscan.controller.Controller``, ``load``, ``save``, ``from_dict``, ``to_dict`` and ``FORMAT``
stay importable here.
"""
from nanoscan.formats import lti_json as lti  # noqa: F401  (the old module imported nanoscan.lti as lti)
from nanoscan.formats.controller_json import FORMAT, Controller, from_dict, load, save, to_dict  # noqa: F401
