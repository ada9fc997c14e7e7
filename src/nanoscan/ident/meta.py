"""The ``meta`` record stored with an identified model in ``model.json`` (docs/identification.md),
and the model file written from plain arrays (without python-control: ``nanoscan identify``).
"""
from __future__ import annotations

from nanoscan.formats import jsonable
from nanoscan.formats.files import write_json_atomic
from nanoscan.formats.lti_json import to_dict


def lti_dict(sys, *, meta: dict | None = None) -> dict:
    """Return the ``nanoscan.lti/1`` dict of ``sys``: :func:`nanoscan.formats.lti_json.to_dict` (the one
    writer; a model with state-space arrays and labels is written without importing python-control)."""
    return to_dict(sys, meta=meta)


def save_model(sys, path, *, meta: dict | None = None) -> None:
    """Write ``sys`` to ``path`` as ``nanoscan.lti/1`` JSON, atomically (see :func:`lti_dict`)."""
    write_json_atomic(path, lti_dict(sys, meta=meta))


def result_meta(result, *, source=None, design_models=None) -> dict:
    """Return the ``meta`` dict stored with an identified model, as plain JSON values.

    Parameters
    ----------
    result : IdentResult
        The result of :func:`nanoscan.ident.identify`.
    source : str, optional
        Where the FRF came from (a path).
    design_models : dict, optional
        {"x": ss, "y": ss} from :func:`nanoscan.ident.reduce_to_design` (or its arrays,
        :func:`~nanoscan.ident.identification.design_model_arrays`); stored under
        ``design_models`` as ``nanoscan.lti/1`` dicts.

    Returns
    -------
    dict
        kind, method, source, order, block_rows, fmin_hz, fmax_hz [Hz], weight, refined,
        poles_hz [Hz], damping, subspace_poles_hz, subspace_damping, fit_percent [%],
        rel_error, subspace_fit_percent, subspace_rel_error, singular_values, warnings,
        first_resonance_hz ({"x", "y"} [Hz]), fs_hz [Hz] (None if unknown) and, if given,
        design_models. Non-finite numbers become None.
    """
    meta = {
        "kind": "identified stage model",
        "method": "frequency-domain subspace (McKelvey, Akcay & Ljung 1996), bilinear map"
                  + (", weighted Levenberg-Marquardt refinement in modal form" if result.refined else ""),
        "source": source, "order": result.order, "block_rows": result.block_rows,
        "fmin_hz": result.fmin_hz, "fmax_hz": result.fmax_hz, "weight": result.weight, "refined": result.refined,
        "poles_hz": result.poles_hz, "damping": result.damping,
        "subspace_poles_hz": result.subspace_poles_hz, "subspace_damping": result.subspace_damping,
        "fit_percent": result.fit_percent, "rel_error": result.rel_error,
        "subspace_fit_percent": result.subspace_fit_percent, "subspace_rel_error": result.subspace_rel_error,
        "singular_values": result.singular_values, "warnings": list(result.warnings),
        "first_resonance_hz": getattr(result, "first_resonance_hz", None) or None,
        "fs_hz": getattr(result, "fs_hz", None),
    }
    if design_models is not None:
        meta["design_models"] = {ax: lti_dict(sys, meta=getattr(sys, "nanoscan_meta", {}))
                                 for ax, sys in design_models.items()}
    return jsonable(meta)
