"""Test vectors of an exported controller and the stdio program that checks the C against them.

``vector_inputs`` draws the inputs, ``vectors_text`` runs the float64 reference of the
exported step (modal ``ss`` or ``sos``) over them and formats the CSV, ``check_source`` is
the C program ``NAME_check.c``. A controller whose reference run is not finite (it diverges)
gets no vectors: a row of NaN would make every build "pass" a comparison that cannot fail.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from nanoscan.formats.files import write_text_atomic
from nanoscan.errors import DesignError
from nanoscan.export.reference import run_reference
from nanoscan.export.sos import run_sos_reference
from nanoscan.export.watchdog import reference_watchdog

_WIDE = (-np.inf, -np.inf), (np.inf, np.inf)


def vector_inputs(real, n_samples: int, u_min, u_max, *, seed: int = 7, run=run_reference,
                  saturating_tail: bool = True):
    """Return (r, v), each (n_samples, 2) [V]: random inputs for the exported test vectors.

    The first 90 % are white noise scaled so the linear output stays within 80 % of the
    smaller limit. The last 10 % add a large error of one sign, then of the other, sized
    to drive the outputs into both limits: saturation and the anti-windup are exercised.

    Parameters
    ----------
    real : Realization or SosRealization
        The exported realization.
    n_samples : int
        Number of rows.
    u_min, u_max : sequence of 2 floats
        Output limits [V].
    seed : int
        Seed of the inputs.
    run : callable
        ``run(real, r, v, u_min, u_max) -> ReferenceRun``: the reference of the exported step
        (``run_reference`` for the modal form, ``sos.run_sos_reference`` for sections).
    saturating_tail : bool
        False: white noise over all rows (the scaling then uses all of them), no saturating tail.

    Returns
    -------
    tuple of ndarray
        ``r`` and ``v``, each of shape (n_samples, 2) [V].

    Raises
    ------
    DesignError
        The controller's linear response to the inputs is not finite (it diverges).
    """
    rng = np.random.default_rng(seed)
    r = rng.standard_normal((n_samples, 2))
    v = rng.standard_normal((n_samples, 2))
    n_lin = max(1, int(0.9 * n_samples)) if saturating_tail else n_samples
    with np.errstate(over="ignore", invalid="ignore"):      # a diverging run is reported below, not warned
        lin = run(real, r[:n_lin], v[:n_lin], *_WIDE).u
    _require_finite(lin, real, "its linear response to the test inputs")
    peak = np.max(np.abs(lin), axis=0)
    room = 0.8 * np.minimum(np.abs(u_min), np.abs(u_max))
    scale = float(np.min(np.where(peak > 0, room / np.where(peak > 0, peak, 1.0), 1.0)))
    r *= scale
    v *= scale
    n_tail = n_samples - n_lin
    if n_tail >= 4:
        q = max(1, n_tail // 4)
        step = run(real, np.ones((q, 2)), np.zeros((q, 2)), *_WIDE).u[-1]
        span = max(np.max(np.abs(u_min)), np.max(np.abs(u_max)))
        g = float(np.min(np.abs(step)))
        big = 2.0 * span / g if g > 0 else 10.0 * scale
        half = n_tail // 2
        r[n_lin:n_lin + half] += big
        r[n_lin + half:] -= big
    return r, v


def _require_finite(u, real, what: str) -> None:
    """Raise DesignError naming the first non-finite sample of ``u`` and the largest pole."""
    bad = ~np.all(np.isfinite(u), axis=1)
    if not bad.any():
        return
    k = int(np.argmax(bad))
    try:
        rho = float(np.max(np.abs(np.linalg.eigvals(real.A)), initial=0.0))
        pole = f"; its largest pole has |z| = {rho:.6g}" + (" (unstable)" if rho > 1 + 1e-12 else "")
    except (AttributeError, np.linalg.LinAlgError):
        pole = ""
    raise DesignError(f"controller diverges: {what} is not finite from sample {k} on{pole}; "
                      "no test vectors written (they would hold NaN)")


def vectors_text(real, prefix: str, u_min, u_max, n_samples: int, *, single: bool, tolerance: str,
                 form: str = "ss", code_id: str | None = None, watchdog=None) -> str:
    """Return the test-vector CSV text: inputs and expected outputs of the exported step from reset.

    Parameters
    ----------
    real : Realization or SosRealization
        The exported realization (modal for ``form="ss"``, sections for ``"sos"``).
    prefix : str
        The C prefix (named in the comments).
    u_min, u_max : sequence of 2 floats
        Output limits [V].
    n_samples : int
        Number of rows.
    single : bool
        The build the vectors are for (named in the comments; the expected values are float64).
    tolerance : str
        The checker's tolerance, in words.
    form : {"ss", "sos"}
        The exported form.
    code_id : str, optional
        Identity of the generated code (``NAME_CODE_ID``); the checker refuses vectors of other code.
    watchdog : nanoscan.export.watchdog.Watchdog, optional
        The exported step is supervised: the expected rows follow it through its trip (the
        saturating tail holds the outputs at their limits long enough to trip it), and the
        mask column is -2 (``P_EFAULT``) from the trip on.

    Returns
    -------
    str
        The CSV text.

    Raises
    ------
    DesignError
        The reference run is not finite (the controller diverges).
    """
    ident = "" if code_id is None else f"; code_id = {code_id}"
    if form == "sos":
        run = run_sos_reference
        r, v = vector_inputs(real, n_samples, u_min, u_max, run=run, saturating_tail=False)
        lines = [f"# nanoscan export-c --form sos test vectors for {prefix} ({'float32' if single else 'float64'} build)"
                 + ident,
                 f"# run {prefix}_init once, then {prefix}_step(r, v) on each row in order; compare u and the mask"]
    else:
        run = run_reference
        r, v = vector_inputs(real, n_samples, u_min, u_max)
        lines = [f"# nanoscan export-c test vectors for {prefix} ({'float32' if single else 'float64'} build)" + ident,
                 f"# run {prefix}_init once, then {prefix}_step(r, v) on each row in order; compare u "
                 "(and the returned saturation mask)"]
    with np.errstate(over="ignore", invalid="ignore"):
        ref = run(real, r, v, u_min, u_max)
    _require_finite(ref.u, real, "its output over the test vectors")
    u_exp, sat_exp = ref.u, ref.sat
    if watchdog is not None:
        u_exp, sat_exp, fault, trip = reference_watchdog(watchdog, r, v, ref.u, ref.sat, u_min, u_max)
        lines.append(f"# watchdog: trips at row {trip} (fault {fault}); rows after it are its safe state, mask -2"
                     if trip is not None else "# watchdog: does not trip on these rows")
    lines.append(f"# fs_hz = {real.fs_hz:.10g}; expected u: float64 reference of the exported step; tolerance: {tolerance}")
    lines.append("k,r_x,r_y,v_x,v_y,u_x,u_y,sat")
    rows = np.column_stack([r, v, u_exp]).tolist()      # Python floats: repr round-trips
    for k, row in enumerate(rows):
        lines.append(f"{k}," + ",".join(repr(x) for x in row) + f",{int(sat_exp[k])}")
    return "\n".join(lines) + "\n"


def write_vectors(path, real, prefix, u_min, u_max, n_samples: int, *, single: bool, tolerance: str,
                  form: str = "ss", code_id: str | None = None) -> Path:
    """Write ``vectors_text(...)`` to ``path`` atomically; return the path."""
    write_text_atomic(path, vectors_text(real, prefix, u_min, u_max, n_samples, single=single, tolerance=tolerance,
                                         form=form, code_id=code_id))
    return Path(path)


_CHECK = r"""/* @P@_check.c: run @P@_step over the exported test vectors and compare (generated by nanoscan export-c).
 *
 * Build with the controller on any target with stdio (host, or an MCU with semihosting/UART stdin):
 *     cc -std=c99 -O2 @P@.c @P@_check.c -o @P@_check -lm && ./@P@_check < @P@_vectors.csv
 * Prints the largest error per output and PASS/FAIL; exit code 0 on PASS. FAIL when any output
 * differs from the expected one by more than the tolerance below, when an expected or computed
 * output is not finite (NaN compares false with everything, so it is counted, not compared),
 * when a returned saturation mask differs from the expected one, or when the vectors were
 * written for other code (their code_id is not @PU@_CODE_ID).
 */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "@P@.h"

#define TOL_ABS @TOL_ABS@   /* volts; @TOL_TEXT@ */

static void compare(double got, double want, double *err, long *bad_nonfinite)
{
    if (!isfinite(got) || !isfinite(want)) {
        (*bad_nonfinite)++;
        return;
    }
    if (fabs(got - want) > *err) *err = fabs(got - want);
}

int main(void)
{
    static @P@_t c;
    char line[1024];
    long k, n = 0, bad_sat = 0, bad_nonfinite = 0;
    int seen_id = 0;   /* 1: the vectors name this code, -1: other code, 0: no code_id */
    double rx, ry, vx, vy, ux, uy, err[2] = {0.0, 0.0};
    int sat;
    @P@_init(&c);
    while (fgets(line, sizeof line, stdin)) {
        @P@_real_t r[2], v[2], u[2];
        int got;
        if (line[0] == '#') {
            const char *id = strstr(line, "code_id = ");
            if (id) seen_id = strncmp(id + 10, @PU@_CODE_ID, strlen(@PU@_CODE_ID)) == 0 ? 1 : -1;
            continue;
        }
        if (line[0] == 'k') continue;
        if (sscanf(line, "%ld,%lf,%lf,%lf,%lf,%lf,%lf,%d", &k, &rx, &ry, &vx, &vy, &ux, &uy, &sat) != 8) {
            fprintf(stderr, "bad line %ld: %s", n, line);
            return 2;
        }
        r[0] = (@P@_real_t)rx; r[1] = (@P@_real_t)ry;
        v[0] = (@P@_real_t)vx; v[1] = (@P@_real_t)vy;
        got = @P@_step(&c, r, v, u);
        compare((double)u[0], ux, &err[0], &bad_nonfinite);
        compare((double)u[1], uy, &err[1], &bad_nonfinite);
        if (got != sat) bad_sat++;
        n++;
    }
    printf("%ld samples: max |u - u_expected| = %.3g V (x), %.3g V (y); tolerance %.3g V; "
           "%ld saturation-flag mismatches; %ld non-finite outputs\n", n, err[0], err[1], (double)TOL_ABS,
           bad_sat, bad_nonfinite);
    if (seen_id != 1)
        printf("these vectors were not written for this code: %s (this code is %s)\n",
               seen_id ? "their code_id differs" : "they name no code_id", @PU@_CODE_ID);
    if (n > 0 && err[0] <= TOL_ABS && err[1] <= TOL_ABS && bad_sat == 0 && bad_nonfinite == 0 && seen_id == 1) {
        printf("PASS\n");
        return 0;
    }
    printf("FAIL\n");
    return 1;
}
"""


def check_source(prefix: str, tol_abs_v: float, tol_text: str) -> str:
    """Return the text of ``prefix_check.c``: a stdio program comparing the step with the vectors CSV.

    Parameters
    ----------
    prefix : str
        The C prefix of the exported controller.
    tol_abs_v : float
        Largest accepted ``|u - u_expected|`` [V].
    tol_text : str
        The tolerance in words (a comment in the program).

    Returns
    -------
    str
        The C source.
    """
    return (_CHECK.replace("@PU@", prefix.upper()).replace("@P@", prefix).replace("@TOL_ABS@", repr(float(tol_abs_v)))
            .replace("@TOL_TEXT@", tol_text))


def write_check_source(path, prefix: str, tol_abs_v: float, tol_text: str) -> Path:
    """Write ``check_source(...)`` to ``path`` atomically; return the path."""
    write_text_atomic(path, check_source(prefix, tol_abs_v, tol_text))
    return Path(path)


def write_sos_vectors(path, real, prefix, u_min, u_max, n_samples: int, *, single: bool, tolerance: str):
    """Write the test-vector CSV of the SOS export (:func:`write_vectors` with ``form="sos"``)."""
    return write_vectors(path, real, prefix, u_min, u_max, n_samples, single=single, tolerance=tolerance, form="sos")
