/* nanoscan._core: the CPython C-API binding of the C99 core.
 *
 * Arrays arrive through the buffer protocol (C-contiguous float64 / int32, validated in
 * Python beforehand and checked again here for type and length), so nothing is copied and
 * numpy headers are not needed at build time. Long runs release the GIL.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>
#include "nanoscan/ns_common.h"
#include "nanoscan/ns_modal.h"
#include "nanoscan/ns_rng.h"
#include "nanoscan/ns_sim.h"
#include "nanoscan/ns_ss.h"
#include "nanoscan/ns_stage.h"

static PyObject *core_version(PyObject *self, PyObject *args) {
    (void)self; (void)args;
    return PyUnicode_FromString(ns_version());
}

/* ---- buffer helpers -------------------------------------------------------------- */

#define MAX_VIEWS 64
typedef struct {
    Py_buffer v[MAX_VIEWS];
    int n;
} views;

static void views_release(views *vs) {
    int i;
    for (i = 0; i < vs->n; ++i) PyBuffer_Release(&vs->v[i]);
    vs->n = 0;
}

/* Get a C-contiguous buffer of `n` items of format 'd' (double) or 'i' (int). */
static void *get_buf(views *vs, PyObject *obj, const char *name, char fmt, Py_ssize_t n, int writable) {
    Py_buffer *b;
    Py_ssize_t itemsize = fmt == 'd' ? (Py_ssize_t)sizeof(double) : (Py_ssize_t)sizeof(int);
    if (vs->n >= MAX_VIEWS) { PyErr_SetString(PyExc_RuntimeError, "too many buffers"); return NULL; }
    if (n < 0 || n > PY_SSIZE_T_MAX / itemsize) { PyErr_Format(PyExc_ValueError, "%s: %zd items is out of range", name, n); return NULL; }
    b = &vs->v[vs->n];
    if (PyObject_GetBuffer(obj, b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s buffer", name, writable ? " writable" : "");
        return NULL;
    }
    vs->n++;
    {
        const char *f = b->format ? b->format : "B";
        if (f[0] == '<' || f[0] == '=' || f[0] == '@') f++;
        if (b->itemsize != itemsize || f[0] != fmt || f[1] != '\0') {
            PyErr_Format(PyExc_TypeError, "%s must hold %s; got format %s", name, fmt == 'd' ? "float64" : "int32",
                         b->format ? b->format : "?");
            return NULL;
        }
    }
    if (b->len != n * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s must hold %zd items; got %zd", name, n, b->len / itemsize);
        return NULL;
    }
    return b->buf;
}

static PyObject *item(PyObject *d, const char *key) {
    PyObject *o = PyDict_GetItemString(d, key);
    if (!o) PyErr_Format(PyExc_KeyError, "stage cfg is missing %s", key);
    return o;
}

static int get_f(PyObject *d, const char *key, double *out) {
    PyObject *o = item(d, key);
    if (!o) return -1;
    *out = PyFloat_AsDouble(o);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int get_i(PyObject *d, const char *key, int *out) {
    PyObject *o = item(d, key);
    long v;
    if (!o) return -1;
    v = PyLong_AsLong(o);
    if (v == -1 && PyErr_Occurred()) return -1;
    if (v < -2147483647L || v > 2147483647L) { PyErr_Format(PyExc_ValueError, "%s out of range", key); return -1; }
    *out = (int)v;
    return 0;
}

static int get_arr(views *vs, PyObject *d, const char *key, char fmt, Py_ssize_t n, const void **out) {
    PyObject *o = item(d, key);
    if (!o) return -1;
    if (n == 0) { *out = NULL; return 0; }
    *out = get_buf(vs, o, key, fmt, n, 0);
    return *out ? 0 : -1;
}

static int fill_axis(views *vs, PyObject *d, ns_axis_cfg *a) {
    if (!PyDict_Check(d)) { PyErr_SetString(PyExc_TypeError, "axis cfg must be a dict"); return -1; }
    if (get_f(d, "dac_range_v", &a->dac_range_v) || get_f(d, "dac_lsb_v", &a->dac_lsb_v) ||
        get_f(d, "amp_gain", &a->amp_gain) || get_f(d, "amp_bias_v", &a->amp_bias_v) ||
        get_f(d, "v_min", &a->v_min) || get_f(d, "v_max", &a->v_max) ||
        get_f(d, "sensor_gain_m_per_v", &a->sensor_gain_m_per_v) || get_f(d, "noise_sigma_v", &a->noise_sigma_v) ||
        get_f(d, "adc_range_v", &a->adc_range_v) || get_f(d, "adc_lsb_v", &a->adc_lsb_v) ||
        get_f(d, "drift_rate_m_per_s", &a->drift_rate_m_per_s) || get_f(d, "drift_phi", &a->drift_phi) ||
        get_f(d, "drift_sigma_m", &a->drift_sigma_m) || get_f(d, "drift_innov_m", &a->drift_innov_m) ||
        get_i(d, "n_play", &a->n_play) || get_i(d, "n_creep", &a->n_creep))
        return -1;
    if (a->n_play < 0 || a->n_creep < 0) { PyErr_SetString(PyExc_ValueError, "negative n_play/n_creep"); return -1; }
    if (get_arr(vs, d, "play_r", 'd', a->n_play, (const void **)&a->play_r) ||
        get_arr(vs, d, "play_w", 'd', a->n_play, (const void **)&a->play_w) ||
        get_arr(vs, d, "creep_a", 'd', a->n_creep, (const void **)&a->creep_a) ||
        get_arr(vs, d, "creep_alpha", 'd', a->n_creep, (const void **)&a->creep_alpha))
        return -1;
    return 0;
}

static int fill_quad(PyObject *d, const char *key, double *out) {
    PyObject *o = item(d, key), *seq;
    Py_ssize_t i;
    if (!o) return -1;
    seq = PySequence_Fast(o, key);
    if (!seq) return -1;
    if (PySequence_Fast_GET_SIZE(seq) != 4) { Py_DECREF(seq); PyErr_Format(PyExc_ValueError, "%s must have 4 items", key); return -1; }
    for (i = 0; i < 4; ++i) {
        out[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (out[i] == -1.0 && PyErr_Occurred()) { Py_DECREF(seq); return -1; }
    }
    Py_DECREF(seq);
    return 0;
}

/* Fill an ns_stage_cfg from the dict built by nanoscan.sim._coeffs (all buffers stay in vs). */
static int fill_stage(views *vs, PyObject *d, ns_stage_cfg *c) {
    PyObject *axes, *delays;
    Py_ssize_t n2, nphi = 0, sum;
    int b;
    memset(c, 0, sizeof *c);
    if (!PyDict_Check(d)) { PyErr_SetString(PyExc_TypeError, "stage cfg must be a dict"); return -1; }
    if (get_f(d, "dt_s", &c->dt_s) || get_i(d, "oversample", &c->oversample) || get_i(d, "n_states", &c->n_states) ||
        get_i(d, "n_blocks", &c->n_blocks))
        return -1;
    if (c->n_states < 0 || c->n_blocks < 0) { PyErr_SetString(PyExc_ValueError, "negative sizes"); return -1; }
    n2 = 2 * (Py_ssize_t)c->n_states;
    if (get_arr(vs, d, "block_size", 'i', c->n_blocks, (const void **)&c->block_size)) return -1;
    for (b = 0, sum = 0; b < c->n_blocks; ++b) {
        sum += c->block_size[b];
        if (c->block_size[b] < 1 || sum > c->n_states) {
            PyErr_SetString(PyExc_ValueError, "block_size: sizes must be >= 1 and sum to n_states");
            return -1;
        }
        nphi += (Py_ssize_t)c->block_size[b] * c->block_size[b];
    }
    if (get_arr(vs, d, "phi", 'd', nphi, (const void **)&c->phi) ||
        get_arr(vs, d, "gamma", 'd', n2, (const void **)&c->gamma) ||
        get_arr(vs, d, "c_v", 'd', n2, (const void **)&c->c_v) ||
        get_arr(vs, d, "c_p", 'd', n2, (const void **)&c->c_p) ||
        fill_quad(d, "d_v", c->d_v) || fill_quad(d, "d_p", c->d_p))
        return -1;
    delays = item(d, "delay_sub");
    axes = item(d, "axis");
    if (!delays || !axes) return -1;
    if (!PyTuple_Check(delays) || !PyArg_ParseTuple(delays, "ii", &c->delay_sub[0], &c->delay_sub[1])) {
        if (!PyErr_Occurred() || PyErr_ExceptionMatches(PyExc_SystemError)) {
            PyErr_Clear();
            PyErr_SetString(PyExc_TypeError, "delay_sub must be a tuple of 2 ints");
        }
        return -1;
    }
    if (get_i(d, "drift_decim", &c->drift_decim)) return -1;
    if (!PyTuple_Check(axes) || PyTuple_GET_SIZE(axes) != 2) { PyErr_SetString(PyExc_TypeError, "axis must be a 2-tuple"); return -1; }
    if (fill_axis(vs, PyTuple_GET_ITEM(axes, 0), &c->axis[0]) || fill_axis(vs, PyTuple_GET_ITEM(axes, 1), &c->axis[1]))
        return -1;
    if (ns_stage_check(c) != NS_OK) { PyErr_SetString(PyExc_ValueError, "stage cfg rejected by ns_stage_check"); return -1; }
    return 0;
}

/* Controller tuple (nx, nu, ny, A, B, C, D, hess) -> ns_ss; state buffers from `mem` (2*nx doubles). */
static int fill_ss(views *vs, PyObject *t, ns_ss *ss, double *mem) {
    int nx, nu, ny, hess;
    PyObject *A, *B, *C, *D;
    const double *a = NULL, *b = NULL, *c = NULL, *dd;
    const char *kind;
    if (!PyArg_ParseTuple(t, "siiiOOOOp", &kind, &nx, &nu, &ny, &A, &B, &C, &D, &hess)) return -1;
    if (nx < 0 || nx > 100000 || nu < 1 || nu > 2 || ny < 1 || ny > 2) { PyErr_SetString(PyExc_ValueError, "bad controller sizes"); return -1; }
    if (nx > 0) {
        if (!(a = get_buf(vs, A, "controller A", 'd', (Py_ssize_t)nx * nx, 0))) return -1;
        if (!(b = get_buf(vs, B, "controller B", 'd', (Py_ssize_t)nx * nu, 0))) return -1;
        if (!(c = get_buf(vs, C, "controller C", 'd', (Py_ssize_t)ny * nx, 0))) return -1;
    }
    if (!(dd = get_buf(vs, D, "controller D", 'd', (Py_ssize_t)ny * nu, 0))) return -1;
    if ((hess ? ns_ss_init_hessenberg : ns_ss_init)(ss, nx, nu, ny, a, b, c, dd, nx ? mem : NULL, nx ? mem + nx : NULL) != NS_OK) {
        PyErr_SetString(PyExc_ValueError, "controller rejected by ns_ss_init");
        return -1;
    }
    return 0;
}

/* Modal tuple ("modal", n1, n2, coef, d) -> ns_modal; state from `mem` (n1 + 2 n2 doubles). */
static int fill_modal(views *vs, PyObject *t, ns_modal *m, double *mem) {
    const char *kind;
    int n1, n2;
    PyObject *co;
    double d;
    const double *coef = NULL;
    if (!PyArg_ParseTuple(t, "siiOd", &kind, &n1, &n2, &co, &d)) return -1;
    if (n1 < 0 || n2 < 0 || n1 > 100000 || n2 > 100000) { PyErr_SetString(PyExc_ValueError, "bad modal sizes"); return -1; }
    if (n1 + n2 > 0 && !(coef = get_buf(vs, co, "modal coef", 'd', 3 * (Py_ssize_t)n1 + 8 * (Py_ssize_t)n2, 0))) return -1;
    if (ns_modal_init(m, n1, n2, coef, d, mem) != NS_OK) { PyErr_SetString(PyExc_ValueError, "ns_modal_init failed"); return -1; }
    return 0;
}

/* Item i of tuple t as an int in [0, hi], or -1 (with an exception set). */
static Py_ssize_t tuple_size(PyObject *t, Py_ssize_t i, Py_ssize_t hi) {
    Py_ssize_t v = PyLong_AsSsize_t(PyTuple_GET_ITEM(t, i));
    if (v == -1 && PyErr_Occurred()) return -1;
    if (v < 0 || v > hi) { PyErr_Format(PyExc_ValueError, "controller size %zd is out of [0, %zd]", v, hi); return -1; }
    return v;
}

#define CTRL_MAX_STATES 100000

/* Number of state doubles a controller tuple needs (2 nx for ss, n1 + 2 n2 for modal), -1 if
 * malformed (with an exception set). */
static Py_ssize_t ctrl_mem(PyObject *t, int *is_modal) {
    PyObject *k;
    const char *kind;
    Py_ssize_t a, b;
    if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) < 1) { PyErr_SetString(PyExc_TypeError, "bad controller tuple"); return -1; }
    k = PyTuple_GET_ITEM(t, 0);
    if (!PyUnicode_Check(k) || !(kind = PyUnicode_AsUTF8(k))) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_TypeError, "bad controller tuple");
        return -1;
    }
    if (strcmp(kind, "ss") == 0 && PyTuple_GET_SIZE(t) == 9) {
        *is_modal = 0;
        a = tuple_size(t, 1, CTRL_MAX_STATES);
        return a < 0 ? -1 : 2 * a;
    }
    if (strcmp(kind, "modal") == 0 && PyTuple_GET_SIZE(t) == 5) {
        *is_modal = 1;
        if ((a = tuple_size(t, 1, CTRL_MAX_STATES)) < 0 || (b = tuple_size(t, 2, CTRL_MAX_STATES)) < 0) return -1;
        return a + 2 * b;
    }
    PyErr_SetString(PyExc_TypeError, "bad controller tuple: ('ss', nx, nu, ny, A, B, C, D, hess) or ('modal', n1, n2, coef, d)");
    return -1;
}

/* Bind the controller tuples of ctrl (0, 1 or 2) to ks/ms and loop; state memory in *kmem
 * (PyMem, freed by the caller). 0, or -1 with an exception set. */
static int bind_ctrl(views *vs, PyObject *ctrl, ns_ss *ks, ns_modal *ms, double **kmem, ns_loop *loop) {
    const Py_ssize_t nk = PyTuple_GET_SIZE(ctrl);
    Py_ssize_t kx0 = 0, kx1 = 0;
    int modal0 = 0, modal1 = 0;
    if (nk > 2) { PyErr_SetString(PyExc_ValueError, "ctrl must hold 0, 1 or 2 controllers"); return -1; }
    if (nk >= 1 && (kx0 = ctrl_mem(PyTuple_GET_ITEM(ctrl, 0), &modal0)) < 0) return -1;
    if (nk == 2 && (kx1 = ctrl_mem(PyTuple_GET_ITEM(ctrl, 1), &modal1)) < 0) return -1;
    if ((nk == 1 && modal0) || (nk == 2 && modal0 != modal1)) {
        PyErr_SetString(PyExc_ValueError, "modal controllers must be a per-axis pair");
        return -1;
    }
    *kmem = PyMem_Malloc((size_t)(kx0 + kx1 + 1) * sizeof(double));
    if (!*kmem) { PyErr_NoMemory(); return -1; }
    if (nk == 2 && modal0) {
        if (fill_modal(vs, PyTuple_GET_ITEM(ctrl, 0), &ms[0], *kmem)) return -1;
        if (fill_modal(vs, PyTuple_GET_ITEM(ctrl, 1), &ms[1], *kmem + kx0)) return -1;
        loop->mx = &ms[0];
        loop->my = &ms[1];
        return 0;
    }
    if (nk >= 1 && fill_ss(vs, PyTuple_GET_ITEM(ctrl, 0), &ks[0], *kmem)) return -1;
    if (nk == 2 && fill_ss(vs, PyTuple_GET_ITEM(ctrl, 1), &ks[1], *kmem + kx0)) return -1;
    if (nk == 1) {
        if (ks[0].nu != 2 || ks[0].ny != 2) { PyErr_SetString(PyExc_ValueError, "a single controller must be 2x2"); return -1; }
        loop->kxy = &ks[0];
    } else if (nk == 2) {
        if (ks[0].nu != 1 || ks[0].ny != 1 || ks[1].nu != 1 || ks[1].ny != 1) {
            PyErr_SetString(PyExc_ValueError, "per-axis controllers must be SISO");
            return -1;
        }
        loop->kx = &ks[0];
        loop->ky = &ks[1];
    }
    return 0;
}

PyDoc_STRVAR(sim_run_doc,
"sim_run(cfg, ctrl, r, uff, pos, meas_v, u_dac, n, seed, flags, hold=0, err_x=0.0, err_y=0.0)\n\n"
"Run ns_sim_run. cfg: dict of the stage coefficients; ctrl: () open loop, (k,) 2x2, or\n"
"(kx, ky) SISO, each (nx, nu, ny, A, B, C, D); r, uff: float64 (n, 2) or None; pos, meas_v,\n"
"u_dac: writable float64 (n, 2); hold, err_x, err_y: the loop's supervision (ns_loop.diverge_*).\n"
"Returns (status, fail_index, sat_x, sat_y, adc_x, adc_y, diverged_axis, diverged_cause).");

static PyObject *core_sim_run(PyObject *self, PyObject *args) {
    PyObject *cfgd, *ctrl, *ro, *uo, *po, *mo, *co, *res = NULL;
    Py_ssize_t n;
    unsigned long long seed;
    unsigned int flags;
    Py_ssize_t hold = 0;
    double err_x = 0.0, err_y = 0.0;
    views vs;
    ns_stage_cfg cfg;
    ns_stage st;
    ns_ss ks[2];
    ns_modal ms[2];
    ns_loop loop;
    ns_sim_stats stats;
    const double *r = NULL, *uff = NULL;
    double *pos, *meas, *ud, *work = NULL, *kmem = NULL;
    size_t wl;
    ns_status s;
    (void)self;
    vs.n = 0;
    if (!PyArg_ParseTuple(args, "O!O!OOOOOnKI|ndd", &PyDict_Type, &cfgd, &PyTuple_Type, &ctrl, &ro, &uo, &po, &mo, &co,
                          &n, &seed, &flags, &hold, &err_x, &err_y))
        return NULL;
    if (hold < 0) { PyErr_SetString(PyExc_ValueError, "hold must be >= 0"); return NULL; }
    if (n < 0 || n > PY_SSIZE_T_MAX / 16) { PyErr_SetString(PyExc_ValueError, "n must be >= 0 (and fit the buffers)"); return NULL; }
    if (fill_stage(&vs, cfgd, &cfg)) goto done;
    if (ro != Py_None && !(r = get_buf(&vs, ro, "r", 'd', 2 * n, 0))) goto done;
    if (uo != Py_None && !(uff = get_buf(&vs, uo, "uff", 'd', 2 * n, 0))) goto done;
    if (!(pos = get_buf(&vs, po, "pos", 'd', 2 * n, 1))) goto done;
    if (!(meas = get_buf(&vs, mo, "meas_v", 'd', 2 * n, 1))) goto done;
    if (!(ud = get_buf(&vs, co, "u_dac", 'd', 2 * n, 1))) goto done;
    memset(&loop, 0, sizeof loop);
    loop.delay = (flags & NS_FX_DELAY) != 0;
    loop.diverge_hold = (long)hold;
    loop.diverge_err_v[0] = err_x;
    loop.diverge_err_v[1] = err_y;
    if (bind_ctrl(&vs, ctrl, ks, ms, &kmem, &loop)) goto done;
    wl = ns_stage_work_len(&cfg);
    work = PyMem_Malloc(wl * sizeof(double));
    if (!work) { PyErr_NoMemory(); goto done; }
    if (ns_stage_init(&st, &cfg, work, wl, (uint64_t)seed, flags) != NS_OK) {
        PyErr_SetString(PyExc_ValueError, "ns_stage_init failed");
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    s = ns_sim_run(&st, &loop, r, uff, (size_t)n, pos, meas, ud, &stats);
    Py_END_ALLOW_THREADS
    res = Py_BuildValue("(innnnnii)", (int)s, (Py_ssize_t)stats.fail_index, (Py_ssize_t)stats.saturated[0],
                        (Py_ssize_t)stats.saturated[1], (Py_ssize_t)stats.adc_clipped[0], (Py_ssize_t)stats.adc_clipped[1],
                        stats.diverged_axis, stats.diverged_cause);
done:
    PyMem_Free(work);
    PyMem_Free(kmem);
    views_release(&vs);
    return res;
}

static PyObject *core_randn(PyObject *self, PyObject *args) {
    unsigned long long seed;
    PyObject *o;
    views vs;
    ns_rng rng;
    double *out;
    Py_ssize_t n;
    (void)self;
    vs.n = 0;
    if (!PyArg_ParseTuple(args, "KO", &seed, &o)) return NULL;
    {
        Py_buffer probe;
        if (PyObject_GetBuffer(o, &probe, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) < 0) return NULL;
        n = probe.len / (Py_ssize_t)sizeof(double);
        PyBuffer_Release(&probe);
    }
    if (!(out = get_buf(&vs, o, "out", 'd', n, 1))) { views_release(&vs); return NULL; }
    ns_rng_init(&rng, (uint64_t)seed);
    Py_BEGIN_ALLOW_THREADS
    ns_rng_fill_normal(&rng, out, (size_t)n);
    Py_END_ALLOW_THREADS
    views_release(&vs);
    Py_RETURN_NONE;
}

static PyObject *core_rand_u64(PyObject *self, PyObject *args) {
    unsigned long long seed;
    Py_ssize_t n, i;
    ns_rng rng;
    PyObject *lst;
    (void)self;
    if (!PyArg_ParseTuple(args, "Kn", &seed, &n)) return NULL;
    if (n < 0 || n > 1000000) { PyErr_SetString(PyExc_ValueError, "n must be in [0, 1e6]"); return NULL; }
    ns_rng_init(&rng, (uint64_t)seed);
    lst = PyList_New(n);
    if (!lst) return NULL;
    for (i = 0; i < n; ++i) PyList_SET_ITEM(lst, i, PyLong_FromUnsignedLongLong(ns_rng_next_u64(&rng)));
    return lst;
}

static PyObject *core_stage_work_len(PyObject *self, PyObject *args) {
    PyObject *cfgd;
    views vs;
    ns_stage_cfg cfg;
    size_t n;
    (void)self;
    vs.n = 0;
    if (!PyArg_ParseTuple(args, "O!", &PyDict_Type, &cfgd)) return NULL;
    if (fill_stage(&vs, cfgd, &cfg)) { views_release(&vs); return NULL; }
    n = ns_stage_work_len(&cfg);
    views_release(&vs);
    return PyLong_FromSize_t(n);
}

static PyMethodDef core_methods[] = {
    {"stage_work_len", core_stage_work_len, METH_VARARGS, "stage_work_len(cfg): ns_stage_work_len of the cfg dict."},
    {"version", core_version, METH_NOARGS, "Version of the C core."},
    {"sim_run", core_sim_run, METH_VARARGS, sim_run_doc},
    {"randn", core_randn, METH_VARARGS, "randn(seed, out): fill float64 buffer out with N(0,1) (ziggurat, xoshiro256**)."},
    {"rand_u64", core_rand_u64, METH_VARARGS, "rand_u64(seed, n): first n raw xoshiro256** outputs after splitmix64 seeding."},
    {NULL, NULL, 0, NULL}
};

static struct PyModuleDef core_module = {
    PyModuleDef_HEAD_INIT, "_core", "nanoscan C99 core", -1, core_methods,
    NULL, NULL, NULL, NULL
};

/* The status codes (ns_common.h), effect flags and limits (ns_stage.h) under their C names,
 * so that Python uses these values instead of copies. */
static int add_constants(PyObject *m) {
    static const struct { const char *name; long value; } k[] = {
        {"NS_OK", NS_OK}, {"NS_ERR_ARG", NS_ERR_ARG}, {"NS_ERR_NONFINITE", NS_ERR_NONFINITE},
        {"NS_ERR_CAPACITY", NS_ERR_CAPACITY}, {"NS_DIVERGED", NS_DIVERGED},
        {"NS_DIVERGED_SATURATED", NS_DIVERGED_SATURATED}, {"NS_DIVERGED_ENVELOPE", NS_DIVERGED_ENVELOPE},
        {"NS_FX_HYSTERESIS", NS_FX_HYSTERESIS}, {"NS_FX_CREEP", NS_FX_CREEP}, {"NS_FX_DRIFT", NS_FX_DRIFT},
        {"NS_FX_NOISE", NS_FX_NOISE}, {"NS_FX_QUANTIZATION", NS_FX_QUANTIZATION},
        {"NS_FX_SATURATION", NS_FX_SATURATION}, {"NS_FX_DELAY", NS_FX_DELAY}, {"NS_FX_ALL", NS_FX_ALL},
        {"NS_STAGE_MAX_DELAY", NS_STAGE_MAX_DELAY}, {"NS_STAGE_MAX_OVERSAMPLE", NS_STAGE_MAX_OVERSAMPLE},
    };
    size_t i;
    for (i = 0; i < sizeof k / sizeof k[0]; ++i)
        if (PyModule_AddIntConstant(m, k[i].name, k[i].value) < 0) return -1;
    return 0;
}

PyMODINIT_FUNC PyInit__core(void) {
    PyObject *m = PyModule_Create(&core_module);
    if (m && add_constants(m) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
