"""Old home of the ``nanoscan.lti/1`` model format; it lives in ``nanoscan.formats.lti_json`` now.

``nanoscan.lti.load``, ``save``, ``from_dict``, ``to_dict`` and ``FORMAT`` stay importable here.
"""
from nanoscan.formats.lti_json import FORMAT, _matrix, from_dict, load, save, to_dict  # noqa: F401
