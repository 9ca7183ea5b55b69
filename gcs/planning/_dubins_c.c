/* The single Dubins query of gcs/planning/dubins.py in C (optional; the Python module falls
 * back to its own code when this is not built).
 *
 * shortest_lengths() is gcs.planning.dubins._shortest_lengths operation for operation: the
 * same libm calls in the same order, Python's float remainder, no contraction into fused
 * multiply-adds (setup.py builds with -ffp-contract=off), so both give the same bits;
 * tests/test_dubins.py compares them on 38,000 queries. shortest_word() adds the pose and
 * radius checks of dubins.as_pose's fast path and returns None for anything else, which the
 * Python side then validates (and refuses with its errors).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

static const double TWO_PI = 2.0 * 3.14159265358979323846;
static const double SNAP = 2.0 * 3.14159265358979323846 - 1e-10;
static PyObject *WORD_NAMES[6];

/* Python's float % (float_rem): the result takes the sign of the divisor. */
static double py_mod(double x, double y) {
    double mod = fmod(x, y);
    if (mod != 0.0) {
        if ((y < 0.0) != (mod < 0.0)) mod += y;
    } else {
        mod = copysign(0.0, y);
    }
    return mod;
}

/* dubins._concentric: the two circles of `turn` closer than 1e-9 m in world coordinates. */
static int concentric(double x0, double y0, double p0, double x1, double y1, double p1, double turn,
                      double r) {
    double sx = x0 - turn * r * sin(p0), sy = y0 + turn * r * cos(p0);
    double fx = x1 - turn * r * sin(p1), fy = y1 + turn * r * cos(p1);
    double dx = fx - sx, dy = fy - sy;
    return dx * dx + dy * dy < 1e-18;
}

/* dubins._sweep: `x % TWO_PI` with round-off next to 2 pi snapped to 0. */
static double sweep(double x) {
    double d = py_mod(x, TWO_PI);
    return d > SNAP ? 0.0 : d;
}

typedef struct {
    double len, t, p, q; /* the shortest word so far: its length over r and its three parts */
    int w;               /* its index in dubins.WORDS */
} Best;

/* The word w (parts t, p, q over r) if it is shorter than the best so far. */
static void consider(Best *b, int w, double t, double p, double q) {
    if (t + p + q < b->len) {
        b->len = t + p + q;
        b->w = w;
        b->t = t;
        b->p = p;
        b->q = q;
    }
}

/* dubins._shortest_lengths; out: word index (WORDS order) and the three lengths in metres. */
static void shortest(double x0, double y0, double p0, double x1, double y1, double p1, double r, int ccc,
                     int *w_out, double out[3]) {
    double dx = x1 - x0, dy = y1 - y0;
    double d = sqrt(dx * dx + dy * dy) / r;
    double phi = atan2(dy, dx);
    double a = py_mod(p0 - phi, TWO_PI);
    double b = py_mod(p1 - phi, TWO_PI);
    double sa = sin(a), ca = cos(a), sb = sin(b), cb = cos(b);
    double near = 4e-18 / (r * r);
    double X, Y, t, p, q;
    /* LSL, the first candidate */
    X = d + sa - sb;
    Y = cb - ca;
    double p2_lsl = X * X + Y * Y;
    int one_arc = p2_lsl < near && concentric(x0, y0, p0, x1, y1, p1, 1.0, r);
    double tl = one_arc ? b : atan2(Y, X);
    t = sweep(tl - a);
    q = sweep(b - tl);
    p = sqrt(p2_lsl);
    Best best = {t + p + q, t, p, q, 0};
    /* RSR */
    X = d - sa + sb;
    Y = ca - cb;
    double p2_rsr = X * X + Y * Y;
    one_arc = p2_rsr < near && concentric(x0, y0, p0, x1, y1, p1, -1.0, r);
    double tr = one_arc ? b : atan2(Y, X);
    consider(&best, 2, sweep(a - tr), sqrt(p2_rsr), sweep(tr - b));
    /* LSR (1) and RSL (3) */
    for (int k = 0; k < 2; k++) {
        double sgn = k ? -1.0 : 1.0;
        X = d + sgn * (sa + sb);
        Y = -sgn * (ca + cb);
        double c2 = X * X + Y * Y;
        double p2 = c2 - 4.0;
        if (p2 < 0.0) {
            double inv = 1.0 / (r * r);
            if (p2 < -1e-9 * (c2 > inv ? c2 : inv)) continue;
            p2 = 0.0;
        }
        p = sqrt(p2);
        double th = atan2(Y, X) - atan2(-2.0 * sgn, p);
        consider(&best, k ? 3 : 1, sweep(sgn * (th - a)), p, sweep(sgn * (th - b)));
    }
    if (ccc) {
        /* RLR (4) on the RSR circles, LRL (5) on the LSL circles */
        for (int k = 0; k < 2; k++) {
            double c = k ? 1.0 - p2_lsl / 8.0 : 1.0 - p2_rsr / 8.0;
            double t0 = k ? tl : tr;
            double sgn = k ? 1.0 : -1.0;
            if (!(-1.0 <= c && c < 1.0)) continue;
            p = TWO_PI - acos(c);
            t = sweep(sgn * (t0 - a) + 0.5 * p);
            consider(&best, k ? 5 : 4, t, p, sweep(sgn * (b - a) - t + p));
        }
    }
    *w_out = best.w;
    out[0] = r * best.t;
    out[1] = r * best.p;
    out[2] = r * best.q;
}

static PyObject *py_shortest_lengths(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 8) {
        PyErr_Format(PyExc_TypeError, "shortest_lengths: expected 8 arguments, got %zd", nargs);
        return NULL;
    }
    double v[7];
    for (int i = 0; i < 7; i++) {
        v[i] = PyFloat_AsDouble(args[i]);
        if (v[i] == -1.0 && PyErr_Occurred()) return NULL;
    }
    int ccc = PyObject_IsTrue(args[7]);
    if (ccc < 0) return NULL;
    int w;
    double out[3];
    shortest(v[0], v[1], v[2], v[3], v[4], v[5], v[6], ccc, &w, out);
    return Py_BuildValue("(iddd)", w, out[0], out[1], out[2]);
}

/* A tuple of three finite floats (exactly), as dubins.as_pose's fast path accepts. */
static int fast_pose(PyObject *o, double xyz[3]) {
    if (!PyTuple_CheckExact(o) || PyTuple_GET_SIZE(o) != 3) return 0;
    for (int i = 0; i < 3; i++) {
        PyObject *e = PyTuple_GET_ITEM(o, i);
        if (!PyFloat_CheckExact(e)) return 0;
        xyz[i] = PyFloat_AS_DOUBLE(e);
        if (!isfinite(xyz[i])) return 0;
    }
    return 1;
}

static PyObject *py_shortest_word(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    double s[3], g[3];
    if (nargs != 3 || !fast_pose(args[0], s) || !fast_pose(args[1], g) || !PyFloat_CheckExact(args[2]))
        Py_RETURN_NONE;
    double r = PyFloat_AS_DOUBLE(args[2]);
    if (!(0.0 < r && r < INFINITY)) Py_RETURN_NONE;
    int w;
    double out[3];
    shortest(s[0], s[1], s[2], g[0], g[1], g[2], r, 1, &w, out);
    return Py_BuildValue("(O(ddd))", WORD_NAMES[w], out[0], out[1], out[2]);
}

static PyMethodDef methods[] = {
    {"shortest_lengths", (PyCFunction)(void (*)(void))py_shortest_lengths, METH_FASTCALL,
     "shortest_lengths(x0, y0, p0, x1, y1, p1, r, ccc) -> (word_index, l1, l2, l3): "
     "gcs.planning.dubins._shortest_lengths in C."},
    {"shortest_word", (PyCFunction)(void (*)(void))py_shortest_word, METH_FASTCALL,
     "shortest_word(start, goal, radius_m) -> (word, (l1, l2, l3)), or None unless both poses are "
     "tuples of three finite floats and the radius a positive finite float."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_dubins_c", "The single Dubins query in C.", -1,
                                    methods};

PyMODINIT_FUNC PyInit__dubins_c(void) {
    static const char *names[6] = {"LSL", "LSR", "RSR", "RSL", "RLR", "LRL"};  /* dubins.WORDS */
    for (int i = 0; i < 6; i++) {
        if (WORD_NAMES[i] == NULL) {
            WORD_NAMES[i] = PyUnicode_InternFromString(names[i]);
            if (WORD_NAMES[i] == NULL) return NULL;
        }
    }
    return PyModule_Create(&module);
}
