/* cbha_kinematics._kernel: the per-configuration float kernels of the kinematics and of the IK step.
 *
 * The one home of these formulas (kinematics.py and ik.py call them; kinematics.batch_tip_pose and
 * ik_reference.reference_step state the same in numpy and test/test_kernel.py holds the two equal):
 *
 *   sinc_terms       A = sin θ/θ, B = (1 − cos θ)/θ² and dA/dt, dB/dt (t = θ², series below 0.01)
 *   segment_terms    eqs. 1-2 of one segment and the derivatives of eq. 2 in q = (θx, θy, s)
 *   tilt_gain        g = φ/ρ of the tilt map (θx, θy) = g·(ax, ay) (eq. 4, module docstring of kinematics)
 *   tilt_jacobian    the tilt and d(θx, θy)/da
 *   two_segment      χ and J = dχ/dl (eqs. 3-6) of two torsion-free segments, unrolled (and χ alone,
 *                    and the segment and tip frames of eqs. 2-3: two_segment_frames)
 *   limit_weights    IK stage 2: W⁻¹ (eq. 8 x Chan & Dubey), centring motion l̇0, r = v − J l̇0, A = J W⁻¹ Jᵀ
 *   eigvals5         IK stage 3 helper: eigenvalues of the 5x5 A (cyclic Jacobi, to machine precision)
 *   cholesky_solve5  IK stage 4 helper: y = (A + λ²I)⁻¹ r by Cholesky
 *   damped_solve5    IK stage 4 of the 5-DOF task: l̇ = l̇0 + W⁻¹Jᵀ y (eq. 7)
 *
 * Plain double arithmetic in the order the former Python-float code used (built with -ffp-contract=off:
 * no fused multiply-add), so the numbers are those of that code to the last bit. Arguments are Python
 * floats, tuples and lists (METH_FASTCALL); a wrong size or a non-finite number raises ValueError.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define SERIES_T 1e-2 /* below θ² = 0.01 the sinc series are used (truncation error < 1e-16) */
#define SERIES_Q 1e-4 /* below (ρ/az)² = 1e-4 the tilt-map series are used */
#define MAX_TUBES 64

/* ---------------------------------------------------------------------------------------- helpers */

/* n doubles from a sequence of exactly n numbers (a list or tuple: no copy; any other sequence, e.g. a
 * numpy array, through PySequence_Fast); all finite. -1 with ValueError / TypeError naming `name`. */
static int read_vec(PyObject *seq, double *out, Py_ssize_t n, const char *name)
{
    PyObject *fast = NULL;
    if (!PyList_Check(seq) && !PyTuple_Check(seq)) {
        fast = PySequence_Fast(seq, "");
        if (fast == NULL) {
            PyErr_Format(PyExc_TypeError, "%s: expected a sequence of %zd numbers, got %.100s", name, n,
                         Py_TYPE(seq)->tp_name);
            return -1;
        }
        seq = fast;
    }
    Py_ssize_t size = PySequence_Fast_GET_SIZE(seq);
    PyObject **items = PySequence_Fast_ITEMS(seq);
    int rc = -1;
    if (size != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd numbers, got %zd", name, n, size);
        goto done;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *o = items[i];
        double x = PyFloat_CheckExact(o) ? PyFloat_AS_DOUBLE(o) : PyFloat_AsDouble(o);
        if (x == -1.0 && PyErr_Occurred()) {
            PyErr_Format(PyExc_TypeError, "%s[%zd]: expected a number, got %.100s", name, i,
                         Py_TYPE(o)->tp_name);
            goto done;
        }
        if (!isfinite(x)) {
            PyErr_Format(PyExc_ValueError, "%s[%zd] is not finite (%R)", name, i, o);
            goto done;
        }
        out[i] = x;
    }
    rc = 0;
done:
    Py_XDECREF(fast);
    return rc;
}

/* The length of a sequence (-1 with TypeError if it is none). */
static Py_ssize_t seq_len(PyObject *seq, const char *name)
{
    if (PyList_Check(seq)) return PyList_GET_SIZE(seq);
    if (PyTuple_Check(seq)) return PyTuple_GET_SIZE(seq);
    Py_ssize_t n = PySequence_Check(seq) ? PySequence_Size(seq) : -1;
    if (n < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: expected a sequence of numbers, got %.100s", name,
                     Py_TYPE(seq)->tp_name);
    }
    return n;
}

static int read_double(PyObject *o, double *out, const char *name)
{
    double x = PyFloat_CheckExact(o) ? PyFloat_AS_DOUBLE(o) : PyFloat_AsDouble(o);
    if (x == -1.0 && PyErr_Occurred()) {
        PyErr_Format(PyExc_TypeError, "%s: expected a number, got %.100s", name, Py_TYPE(o)->tp_name);
        return -1;
    }
    if (!isfinite(x)) {
        PyErr_Format(PyExc_ValueError, "%s is not finite (%R)", name, o);
        return -1;
    }
    *out = x;
    return 0;
}

static int check_nargs(Py_ssize_t nargs, Py_ssize_t lo, Py_ssize_t hi, const char *fn)
{
    if (nargs < lo || nargs > hi) {
        if (lo == hi)
            PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments (%zd given)", fn, lo, nargs);
        else
            PyErr_Format(PyExc_TypeError, "%s() takes %zd to %zd arguments (%zd given)", fn, lo, hi, nargs);
        return -1;
    }
    return 0;
}

/* A new tuple / list of n Python floats. */
static PyObject *tuple_of(const double *x, Py_ssize_t n)
{
    PyObject *t = PyTuple_New(n);
    if (t == NULL) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(x[i]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, f);
    }
    return t;
}

static PyObject *list_of(const double *x, Py_ssize_t n)
{
    PyObject *t = PyList_New(n);
    if (t == NULL) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(x[i]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyList_SET_ITEM(t, i, f);
    }
    return t;
}

/* ----------------------------------------------------------------------- eqs. 1-2: one segment */

/* A = sin θ/θ, B = (1 − cos θ)/θ² and dA/dt, dB/dt for t = θ² (Taylor series below SERIES_T). */
static void sinc_terms_c(double t, double *A, double *B, double *dA, double *dB)
{
    if (t < SERIES_T) {
        *A = 1.0 + t * (-1.0 / 6 + t * (1.0 / 120 + t * (-1.0 / 5040 + t * (1.0 / 362880 - t / 39916800))));
        *B = 0.5 + t * (-1.0 / 24 + t * (1.0 / 720 + t * (-1.0 / 40320 + t * (1.0 / 3628800 - t / 479001600))));
        *dA = -1.0 / 6 + t * (1.0 / 60 + t * (-1.0 / 1680 + t * (1.0 / 90720 - t / 7983360)));
        *dB = -1.0 / 24 + t * (1.0 / 360 + t * (-1.0 / 13440 + t * (1.0 / 907200 - t / 95800320)));
        return;
    }
    double th = sqrt(t), sn = sin(th), cs = cos(th);
    double a = sn / th, b = (1.0 - cs) / t; /* t >= 0.01: cancellation costs < 3e-14 relative */
    *A = a;
    *B = b;
    *dA = (cs - a) / (2.0 * t);
    *dB = (a - 2.0 * b) / (2.0 * t);
}

/* Eqs. 1-2 of one segment: tube lengths l1..l3, c1 = 1/(3r), c2 = 1/(√3·r). Eq. 1 as bending components
 * u = θx = (l2 + l3 − 2 l1)·c1, v = θy = (l3 − l2)·c2, s = (l1 + l2 + l3)/3; eq. 2 torsion-free,
 * R = [[1 − B u², −B u v, A u], [−B u v, 1 − B v², A v], [−A u, −A v, 1 − B θ²]], p = s·(B u, B v, A).
 * Rp (18): R as (r00, r01, r02, r11, r12, r22), p, ∂p/∂θx, ∂p/∂θy, ∂p/∂s; dR (12, when wanted): ∂R/∂θx,
 * ∂R/∂θy in R's 6-form, by the chain rule with ∂A/∂θx = 2θx·A'(t), ∂B/∂θx = 2θx·B'(t). */
static void segment_terms_c(double l1, double l2, double l3, double c1, double c2, double *Rp, double *dR)
{
    double u = (l2 + l3 - 2.0 * l1) * c1, v = (l3 - l2) * c2, s = (l1 + l2 + l3) * (1.0 / 3.0);
    double t = u * u + v * v;
    double A, B, dA, dB;
    sinc_terms_c(t, &A, &B, &dA, &dB);
    double Bu = B * u, Bv = B * v;
    Rp[0] = 1.0 - Bu * u;
    Rp[1] = -Bu * v;
    Rp[2] = A * u;
    Rp[3] = 1.0 - Bv * v;
    Rp[4] = A * v;
    Rp[5] = 1.0 - B * t;
    Rp[6] = s * Bu;
    Rp[7] = s * Bv;
    Rp[8] = s * A;
    double e = 2.0 * dB, f = 2.0 * dA;
    double uu = u * u, vv = v * v, uv = u * v;
    Rp[9] = s * (e * uu + B);
    Rp[10] = s * e * uv;
    Rp[11] = s * f * u;
    Rp[12] = s * e * uv;
    Rp[13] = s * (e * vv + B);
    Rp[14] = s * f * v;
    Rp[15] = B * u;
    Rp[16] = B * v;
    Rp[17] = A;
    if (dR == NULL) return;
    double w = dB * t + B;
    dR[0] = -2.0 * u * (dB * uu + B);
    dR[1] = -v * (e * uu + B);
    dR[2] = f * uu + A;
    dR[3] = -e * u * vv;
    dR[4] = f * uv;
    dR[5] = -2.0 * u * w;
    dR[6] = -e * v * uu;
    dR[7] = -u * (e * vv + B);
    dR[8] = f * uv;
    dR[9] = -2.0 * v * (dB * vv + B);
    dR[10] = f * vv + A;
    dR[11] = -2.0 * v * w;
}

/* --------------------------------------------------------------------------------- eq. 4: tilt */

/* Taylor series of atan(√q)/√q in q < SERIES_Q. */
static double tilt_series(double q)
{
    return 1.0 + q * (-1.0 / 3 + q * (1.0 / 5 + q * (-1.0 / 7 + q * (1.0 / 9))));
}

/* g = φ/ρ of the tilt map (θx, θy) = g·(ax, ay), φ = atan2(ρ, az), ρ = √(ax² + ay²). */
static double tilt_gain_c(double ax, double ay, double az)
{
    double rho2 = ax * ax + ay * ay;
    if (az > 0.0 && rho2 < SERIES_Q * az * az) return tilt_series(rho2 / (az * az)) / az;
    double rho = sqrt(rho2);
    return atan2(rho, az) / rho;
}

/* Tilt (θx, θy) of the unit z axis a and the rows T0, T1 of d(θx, θy)/da (chain rule):
 * d tilt_i/d a_j = g δij + a_i a_j h (j = x, y), d tilt_i/d az = −a_i m, with h = (dg/dρ)/ρ and
 * m = 1/(ρ² + az²). */
static void tilt_jacobian_c(double ax, double ay, double az, double *tilt, double *T0, double *T1)
{
    double rho2 = ax * ax + ay * ay;
    double n2 = rho2 + az * az;
    double g, h;
    if (az > 0.0 && rho2 < SERIES_Q * az * az) {
        double q = rho2 / (az * az);
        g = tilt_series(q) / az;
        h = (-2.0 / 3 + q * (4.0 / 5 + q * (-6.0 / 7 + q * (8.0 / 9 - q * (10.0 / 11))))) / (az * az * az);
    } else {
        double rho = sqrt(rho2);
        double phi = atan2(rho, az);
        g = phi / rho;
        h = (rho * az / n2 - phi) / (rho2 * rho);
    }
    double m = 1.0 / n2;
    double hx = h * ax, hy = h * ay;
    tilt[0] = g * ax;
    tilt[1] = g * ay;
    T0[0] = g + hx * ax;
    T0[1] = hx * ay;
    T0[2] = -ax * m;
    T1[0] = hy * ax;
    T1[1] = g + hy * ay;
    T1[2] = -ay * m;
}

/* ------------------------------------------------------------------- eqs. 3-6: two segments */

/* Per-geometry constants of two_segment, packed by geometry_constants() into a bytes object. */
typedef struct {
    double k1, k2, K1, K2; /* c1, c2 of segment 1 and of segment 2 (eq. 1's dq/dl) */
    double has_mount;      /* 1.0: apply M, o (eq. 3's base transform H_1b^w), 0.0: identity */
    double M[9];           /* Ry(mount_pitch_rad), row-major (the identity without a mount) */
    double o[3];           /* mount_offset_m */
} Geometry2;

static void mv(const double *M, const double *x, double *y)
{
    double a = x[0], b = x[1], c = x[2];
    y[0] = M[0] * a + M[1] * b + M[2] * c;
    y[1] = M[3] * a + M[4] * b + M[5] * c;
    y[2] = M[6] * a + M[7] * b + M[8] * c;
}

/* χ and the Jacobian rows of two torsion-free segments. rows: 0 (χ only), 3 (position rows d(x, y, z)/dl)
 * or 5 (all: dθx/dl, dθy/dl, then the position rows); J row-major 5 x 6, the first `rows` used.
 *
 * Eq. 2 per segment (segment_terms_c) -> eq. 3, tip p = p1 + R1·p2, axis a = R1·a2, and their derivatives
 * in each segment's q = (θx, θy, s): segment 1 ∂p/∂q1 = ∂p1/∂q1 + ∂R1/∂q1·p2, segment 2 ∂p/∂q2 =
 * R1·∂p2/∂q2, each pre-scaled by dq/dl of eq. 1 -> world frame (M·p + o, M·a, M·∂/∂q) -> tube columns
 * (∂s − 2∂θx, ∂θx − ∂θy + ∂s, ∂θx + ∂θy + ∂s) -> tilt rows T·∂a/∂q (eqs. 5-6). */
static void two_segment_c(const Geometry2 *G, const double *l, int rows, double *chi, double *J)
{
    const double k1 = G->k1, k2 = G->k2, K1 = G->K1, K2 = G->K2, third = 1.0 / 3.0;
    double s1[18], d1[12], s2[18], d2[12];
    segment_terms_c(l[0], l[1], l[2], k1, k2, s1, d1);
    segment_terms_c(l[3], l[4], l[5], K1, K2, s2, rows == 5 ? d2 : NULL);
    const double r00 = s1[0], r01 = s1[1], r02 = s1[2], r11 = s1[3], r12 = s1[4], r22 = s1[5];
    const double p1x = s1[6], p1y = s1[7], p1z = s1[8];
    const double a2x = s2[2], a2y = s2[4], a2z = s2[5], p2x = s2[6], p2y = s2[7], p2z = s2[8];
    /* eq. 3: p = p1 + R1·p2, a = R1·a2 (base frame); R1 = [[r00, r01, r02], [r01, r11, r12], [−r02, −r12, r22]] */
    double p[3] = {p1x + r00 * p2x + r01 * p2y + r02 * p2z, p1y + r01 * p2x + r11 * p2y + r12 * p2z,
                   p1z - r02 * p2x - r12 * p2y + r22 * p2z};
    double a[3] = {r00 * a2x + r01 * a2y + r02 * a2z, r01 * a2x + r11 * a2y + r12 * a2z,
                   -r02 * a2x - r12 * a2y + r22 * a2z};
    const int mount = G->has_mount != 0.0;
    if (mount) {
        mv(G->M, p, p);
        p[0] += G->o[0];
        p[1] += G->o[1];
        p[2] += G->o[2];
        mv(G->M, a, a);
    }
    chi[2] = p[0];
    chi[3] = p[1];
    chi[4] = p[2];
    if (rows != 5) {
        double g = tilt_gain_c(a[0], a[1], a[2]);
        chi[0] = g * a[0];
        chi[1] = g * a[1];
        if (rows == 0) return;
    }
    const double m00u = d1[0], m01u = d1[1], m02u = d1[2], m11u = d1[3], m12u = d1[4], m22u = d1[5];
    const double m00v = d1[6], m01v = d1[7], m02v = d1[8], m11v = d1[9], m12v = d1[10], m22v = d1[11];
    const double p1ux = s1[9], p1uy = s1[10], p1uz = s1[11], p1vx = s1[12], p1vy = s1[13], p1vz = s1[14];
    const double p1sx = s1[15], p1sy = s1[16], p1sz = s1[17];
    const double qux = s2[9], quy = s2[10], quz = s2[11], qvx = s2[12], qvy = s2[13], qvz = s2[14];
    const double qsx = s2[15], qsy = s2[16], qsz = s2[17];
    double du[3] = {(p1ux + m00u * p2x + m01u * p2y + m02u * p2z) * k1,
                    (p1uy + m01u * p2x + m11u * p2y + m12u * p2z) * k1,
                    (p1uz - m02u * p2x - m12u * p2y + m22u * p2z) * k1};
    double dv[3] = {(p1vx + m00v * p2x + m01v * p2y + m02v * p2z) * k2,
                    (p1vy + m01v * p2x + m11v * p2y + m12v * p2z) * k2,
                    (p1vz - m02v * p2x - m12v * p2y + m22v * p2z) * k2};
    double ds[3] = {p1sx * third, p1sy * third, p1sz * third};
    double dU[3] = {(r00 * qux + r01 * quy + r02 * quz) * K1, (r01 * qux + r11 * quy + r12 * quz) * K1,
                    (r22 * quz - r02 * qux - r12 * quy) * K1};
    double dV[3] = {(r00 * qvx + r01 * qvy + r02 * qvz) * K2, (r01 * qvx + r11 * qvy + r12 * qvz) * K2,
                    (r22 * qvz - r02 * qvx - r12 * qvy) * K2};
    double dS[3] = {(r00 * qsx + r01 * qsy + r02 * qsz) * third, (r01 * qsx + r11 * qsy + r12 * qsz) * third,
                    (r22 * qsz - r02 * qsx - r12 * qsy) * third};
    /* tube columns of each segment, then the world frame (M·column, as rotating each column vector) */
    double *P = J + (rows == 5 ? 12 : 0); /* the position rows */
    for (int i = 0; i < 3; i++) {
        double ux = du[i], vx = dv[i], sx = ds[i], Ux = dU[i], Vx = dV[i], Sx = dS[i];
        double *row = P + 6 * i;
        row[0] = sx - 2.0 * ux;
        row[1] = ux - vx + sx;
        row[2] = ux + vx + sx;
        row[3] = Sx - 2.0 * Ux;
        row[4] = Ux - Vx + Sx;
        row[5] = Ux + Vx + Sx;
    }
    if (mount) {
        for (int c = 0; c < 6; c++) {
            double col[3] = {P[c], P[6 + c], P[12 + c]};
            mv(G->M, col, col);
            P[c] = col[0];
            P[6 + c] = col[1];
            P[12 + c] = col[2];
        }
    }
    if (rows != 5) return;
    /* ∂a/∂q1 = ∂R1/∂q1·a2, ∂a/∂q2 = R1·∂a2/∂q2 (b2 = ∂a2/∂θx, c2 = ∂a2/∂θy: third columns of ∂R2/∂q2),
     * times dq/dl */
    const double b2x = d2[2], b2y = d2[4], b2z = d2[5], c2x = d2[8], c2y = d2[10], c2z = d2[11];
    double eu[3] = {(m00u * a2x + m01u * a2y + m02u * a2z) * k1, (m01u * a2x + m11u * a2y + m12u * a2z) * k1,
                    (m22u * a2z - m02u * a2x - m12u * a2y) * k1};
    double ev[3] = {(m00v * a2x + m01v * a2y + m02v * a2z) * k2, (m01v * a2x + m11v * a2y + m12v * a2z) * k2,
                    (m22v * a2z - m02v * a2x - m12v * a2y) * k2};
    double eU[3] = {(r00 * b2x + r01 * b2y + r02 * b2z) * K1, (r01 * b2x + r11 * b2y + r12 * b2z) * K1,
                    (r22 * b2z - r02 * b2x - r12 * b2y) * K1};
    double eV[3] = {(r00 * c2x + r01 * c2y + r02 * c2z) * K2, (r01 * c2x + r11 * c2y + r12 * c2z) * K2,
                    (r22 * c2z - r02 * c2x - r12 * c2y) * K2};
    if (mount) {
        mv(G->M, eu, eu);
        mv(G->M, ev, ev);
        mv(G->M, eU, eU);
        mv(G->M, eV, eV);
    }
    double T0[3], T1[3];
    tilt_jacobian_c(a[0], a[1], a[2], chi, T0, T1);
    /* tilt rows T·∂a/∂q (T = d(θx, θy)/da, rows T0 and T1), then the tube columns */
    double u = T0[0] * eu[0] + T0[1] * eu[1] + T0[2] * eu[2], v = T0[0] * ev[0] + T0[1] * ev[1] + T0[2] * ev[2];
    double U = T0[0] * eU[0] + T0[1] * eU[1] + T0[2] * eU[2], V = T0[0] * eV[0] + T0[1] * eV[1] + T0[2] * eV[2];
    double w = T1[0] * eu[0] + T1[1] * eu[1] + T1[2] * eu[2], x = T1[0] * ev[0] + T1[1] * ev[1] + T1[2] * ev[2];
    double W = T1[0] * eU[0] + T1[1] * eU[1] + T1[2] * eU[2], X = T1[0] * eV[0] + T1[1] * eV[1] + T1[2] * eV[2];
    double *t0 = J, *t1 = J + 6;
    t0[0] = -2.0 * u;
    t0[1] = u - v;
    t0[2] = u + v;
    t0[3] = -2.0 * U;
    t0[4] = U - V;
    t0[5] = U + V;
    t1[0] = -2.0 * w;
    t1[1] = w - x;
    t1[2] = w + x;
    t1[3] = -2.0 * W;
    t1[4] = W - X;
    t1[5] = W + X;
}

/* ------------------------------------------------------------------ the 5x5 algebra (IK stages 3-4) */

/* Upper triangle, row-major (A00, A01, …, A04, A11, …, A44) -> full symmetric 5x5. */
static void full5(const double *A, double M[5][5])
{
    int k = 0;
    for (int i = 0; i < 5; i++)
        for (int j = i; j < 5; j++) M[i][j] = M[j][i] = A[k++];
}

/* Eigenvalues (ascending) of the symmetric 5x5 M by the cyclic Jacobi method (Rutishauser 1971; the
 * form of Numerical Recipes' jacobi): each rotation annihilates one off-diagonal entry; sweeps until the
 * off-diagonal part is exactly zero (quadratic convergence: 5-8 sweeps), diagonal updates accumulated
 * separately per sweep for accuracy. Returns the number of sweeps, -1 if 60 were not enough. */
static int jacobi5(double a[5][5], double *d)
{
    double b[5], z[5];
    for (int i = 0; i < 5; i++) b[i] = d[i] = a[i][i], z[i] = 0.0;
    for (int sweep = 1; sweep <= 60; sweep++) {
        double off = 0.0;
        for (int p = 0; p < 4; p++)
            for (int q = p + 1; q < 5; q++) off += fabs(a[p][q]);
        if (off == 0.0) {
            /* insertion sort, ascending */
            for (int i = 1; i < 5; i++) {
                double x = d[i];
                int j = i - 1;
                while (j >= 0 && d[j] > x) d[j + 1] = d[j], j--;
                d[j + 1] = x;
            }
            return sweep - 1;
        }
        double thresh = sweep < 4 ? 0.2 * off / 25.0 : 0.0;
        for (int p = 0; p < 4; p++) {
            for (int q = p + 1; q < 5; q++) {
                double g = 100.0 * fabs(a[p][q]);
                if (sweep > 4 && fabs(d[p]) + g == fabs(d[p]) && fabs(d[q]) + g == fabs(d[q])) {
                    a[p][q] = 0.0; /* below the last bit of both diagonal entries */
                } else if (fabs(a[p][q]) > thresh) {
                    double h = d[q] - d[p], t;
                    if (fabs(h) + g == fabs(h)) {
                        t = a[p][q] / h;
                    } else {
                        double theta = 0.5 * h / a[p][q];
                        t = 1.0 / (fabs(theta) + sqrt(1.0 + theta * theta));
                        if (theta < 0.0) t = -t;
                    }
                    double c = 1.0 / sqrt(1 + t * t), s = t * c, tau = s / (1.0 + c);
                    h = t * a[p][q];
                    z[p] -= h;
                    z[q] += h;
                    d[p] -= h;
                    d[q] += h;
                    a[p][q] = 0.0;
                    for (int j = 0; j < 5; j++) {
                        if (j == p || j == q) continue;
                        /* rotate rows/columns p, q of the upper triangle */
                        double *apj = j < p ? &a[j][p] : &a[p][j];
                        double *aqj = j < q ? &a[j][q] : &a[q][j];
                        double g2 = *apj, h2 = *aqj;
                        *apj = g2 - s * (h2 + g2 * tau);
                        *aqj = h2 + s * (g2 - h2 * tau);
                    }
                }
            }
        }
        for (int i = 0; i < 5; i++) {
            b[i] += z[i];
            d[i] = b[i];
            z[i] = 0.0;
        }
    }
    return -1;
}

/* y = (A + λ²I)⁻¹ r by Cholesky, A + λ²I = L Lᵀ, L z = r, Lᵀ y = z. 0 if A + λ²I is not positive definite
 * (a pivot ≤ 0 or NaN, where LAPACK dposv returns info > 0), else 1. */
static int cholesky_solve5_c(const double *A, double lam2, const double *r, double *y)
{
    const double a00 = A[0], a01 = A[1], a02 = A[2], a03 = A[3], a04 = A[4], a11 = A[5], a12 = A[6],
                 a13 = A[7], a14 = A[8], a22 = A[9], a23 = A[10], a24 = A[11], a33 = A[12], a34 = A[13],
                 a44 = A[14];
    double d = a00 + lam2;
    if (!(d > 0.0)) return 0;
    double i0 = 1.0 / sqrt(d);
    double l10 = a01 * i0, l20 = a02 * i0, l30 = a03 * i0, l40 = a04 * i0;
    d = a11 + lam2 - l10 * l10;
    if (!(d > 0.0)) return 0;
    double i1 = 1.0 / sqrt(d);
    double l21 = (a12 - l20 * l10) * i1, l31 = (a13 - l30 * l10) * i1, l41 = (a14 - l40 * l10) * i1;
    d = a22 + lam2 - l20 * l20 - l21 * l21;
    if (!(d > 0.0)) return 0;
    double i2 = 1.0 / sqrt(d);
    double l32 = (a23 - l30 * l20 - l31 * l21) * i2, l42 = (a24 - l40 * l20 - l41 * l21) * i2;
    d = a33 + lam2 - l30 * l30 - l31 * l31 - l32 * l32;
    if (!(d > 0.0)) return 0;
    double i3 = 1.0 / sqrt(d);
    double l43 = (a34 - l40 * l30 - l41 * l31 - l42 * l32) * i3;
    d = a44 + lam2 - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43;
    if (!(d > 0.0)) return 0;
    double i4 = 1.0 / sqrt(d);
    double z0 = r[0] * i0; /* L z = r (L_kk = 1/i_k) */
    double z1 = (r[1] - l10 * z0) * i1;
    double z2 = (r[2] - l20 * z0 - l21 * z1) * i2;
    double z3 = (r[3] - l30 * z0 - l31 * z1 - l32 * z2) * i3;
    y[4] = (r[4] - l40 * z0 - l41 * z1 - l42 * z2 - l43 * z3) * i4 * i4; /* Lᵀ y = z */
    y[3] = (z3 - l43 * y[4]) * i3;
    y[2] = (z2 - l32 * y[3] - l42 * y[4]) * i2;
    y[1] = (z1 - l21 * y[2] - l31 * y[3] - l41 * y[4]) * i1;
    y[0] = (z0 - l10 * y[1] - l20 * y[2] - l30 * y[3] - l40 * y[4]) * i0;
    return 1;
}

/* ------------------------------------------------------------------------------ Python wrappers */

static PyObject *py_sinc_terms(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double t, A, B, dA, dB;
    if (check_nargs(nargs, 1, 1, "sinc_terms") < 0 || read_double(args[0], &t, "t") < 0) return NULL;
    if (t < 0.0) return PyErr_Format(PyExc_ValueError, "sinc_terms: t (the squared bending angle) must be >= 0, got %R", args[0]);
    sinc_terms_c(t, &A, &B, &dA, &dB);
    double out[4] = {A, B, dA, dB};
    return tuple_of(out, 4);
}

static PyObject *py_segment_terms(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *names[5] = {"l1", "l2", "l3", "c1", "c2"};
    double x[5], Rp[18], dR[12];
    if (check_nargs(nargs, 5, 6, "segment_terms") < 0) return NULL;
    for (int i = 0; i < 5; i++)
        if (read_double(args[i], &x[i], names[i]) < 0) return NULL;
    int derivs = 1;
    if (nargs == 6 && (derivs = PyObject_IsTrue(args[5])) < 0) return NULL;
    segment_terms_c(x[0], x[1], x[2], x[3], x[4], Rp, derivs ? dR : NULL);
    PyObject *a = tuple_of(Rp, 18);
    if (a == NULL) return NULL;
    PyObject *b = derivs ? tuple_of(dR, 12) : PyTuple_New(0);
    if (b == NULL) {
        Py_DECREF(a);
        return NULL;
    }
    return Py_BuildValue("(NN)", a, b);
}

static int read_axis(PyObject *const *args, Py_ssize_t nargs, const char *fn, double *a)
{
    static const char *names[3] = {"ax", "ay", "az"};
    if (check_nargs(nargs, 3, 3, fn) < 0) return -1;
    for (int i = 0; i < 3; i++)
        if (read_double(args[i], &a[i], names[i]) < 0) return -1;
    if (a[0] == 0.0 && a[1] == 0.0 && !(a[2] > 0.0)) {
        PyErr_Format(PyExc_ValueError, "%s: the tilt of the z axis (0, 0, %R) is undefined", fn, args[2]);
        return -1;
    }
    return 0;
}

static PyObject *py_tilt_gain(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double a[3];
    if (read_axis(args, nargs, "tilt_gain", a) < 0) return NULL;
    return PyFloat_FromDouble(tilt_gain_c(a[0], a[1], a[2]));
}

static PyObject *py_tilt_jacobian(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double a[3], tilt[2], T0[3], T1[3];
    if (read_axis(args, nargs, "tilt_jacobian", a) < 0) return NULL;
    tilt_jacobian_c(a[0], a[1], a[2], tilt, T0, T1);
    return Py_BuildValue("(dd(ddd)(ddd))", tilt[0], tilt[1], T0[0], T0[1], T0[2], T1[0], T1[1], T1[2]);
}

/* geometry_constants(c1, c2, mount, offset): c1, c2 the (1/(3r), 1/(√3 r)) of both segments (2-tuples),
 * mount None or the row-major 9-tuple of Ry(mount_pitch_rad), offset the 3-tuple mount_offset_m. */
static PyObject *py_geometry_constants(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Geometry2 G;
    double c1[2], c2[2];
    memset(&G, 0, sizeof G);
    if (check_nargs(nargs, 4, 4, "geometry_constants") < 0 || read_vec(args[0], c1, 2, "c1") < 0 ||
        read_vec(args[1], c2, 2, "c2") < 0 || read_vec(args[3], G.o, 3, "offset") < 0)
        return NULL;
    G.k1 = c1[0], G.k2 = c2[0], G.K1 = c1[1], G.K2 = c2[1];
    if (args[2] != Py_None) {
        if (read_vec(args[2], G.M, 9, "mount") < 0) return NULL;
        G.has_mount = 1.0;
    } else {
        G.M[0] = G.M[4] = G.M[8] = 1.0; /* identity: two_segment_frames composes with it */
        G.has_mount = G.o[0] != 0.0 || G.o[1] != 0.0 || G.o[2] != 0.0;
    }
    return PyBytes_FromStringAndSize((const char *)&G, sizeof G);
}

static const Geometry2 *read_geometry(PyObject *o)
{
    if (!PyBytes_CheckExact(o) || PyBytes_GET_SIZE(o) != (Py_ssize_t)sizeof(Geometry2)) {
        PyErr_SetString(PyExc_TypeError, "constants: expected the bytes of geometry_constants()");
        return NULL;
    }
    return (const Geometry2 *)PyBytes_AS_STRING(o);
}

static PyObject *rows_list(const double *J, int rows, int n)
{
    PyObject *out = PyList_New(rows);
    if (out == NULL) return NULL;
    for (int i = 0; i < rows; i++) {
        PyObject *row = list_of(J + n * i, n);
        if (row == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, i, row);
    }
    return out;
}

static int read_lengths(const Geometry2 **G, double *l, PyObject *const *args)
{
    if ((*G = read_geometry(args[0])) == NULL || read_vec(args[1], l, 6, "lengths") < 0) return -1;
    for (int i = 0; i < 6; i++)
        if (!(l[i] > 0.0)) {
            PyObject *x = PyFloat_FromDouble(l[i]);
            if (x != NULL) {
                PyErr_Format(PyExc_ValueError, "lengths[%d] must be > 0 m, got %R", i, x);
                Py_DECREF(x);
            }
            return -1;
        }
    return 0;
}

/* two_segment(constants, lengths, with_tilt) -> (χ 5-tuple, J rows: a list of 5 lists of 6 floats, or of
 * the 3 position rows without with_tilt): the fields of a kinematics.PoseJacobian. */
static PyObject *py_two_segment(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double l[6], chi[5], J[30];
    const Geometry2 *G;
    int tilt;
    if (check_nargs(nargs, 3, 3, "two_segment") < 0 || read_lengths(&G, l, args) < 0 ||
        (tilt = PyObject_IsTrue(args[2])) < 0)
        return NULL;
    int rows = tilt ? 5 : 3;
    two_segment_c(G, l, rows, chi, J);
    PyObject *c = tuple_of(chi, 5);
    if (c == NULL) return NULL;
    PyObject *r = rows_list(J, rows, 6);
    if (r == NULL) {
        Py_DECREF(c);
        return NULL;
    }
    return Py_BuildValue("(NN)", c, r);
}

/* two_segment_pose(constants, lengths) -> χ (5-tuple) only (eqs. 3-4, kinematics.tip_pose). */
static PyObject *py_two_segment_pose(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double l[6], chi[5];
    const Geometry2 *G;
    if (check_nargs(nargs, 2, 2, "two_segment_pose") < 0 || read_lengths(&G, l, args) < 0) return NULL;
    two_segment_c(G, l, 0, chi, NULL);
    return tuple_of(chi, 5);
}

/* two_segment_frames(constants, lengths) -> ([(R1, p1), (R2, p2)], R_tip, p_tip) (kinematics.chain_frames):
 * eq. 2 per segment, R as a row-major 9-tuple (torsion-free: [[r00, r01, r02], [r01, r11, r12],
 * [−r02, −r12, r22]]) and p, each in the frame of the end of the segment before; eq. 3's chain from the base
 * transform, P ← P + Q·p_k, Q ← Q·R_k (Q = M, P = o at the base), the tip in the world frame. */
static PyObject *py_two_segment_frames(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double l[6], Q[9], P[3], R[2][9], p[2][3];
    const Geometry2 *G;
    if (check_nargs(nargs, 2, 2, "two_segment_frames") < 0 || read_lengths(&G, l, args) < 0) return NULL;
    memcpy(Q, G->M, sizeof Q);
    memcpy(P, G->o, sizeof P);
    const double c1[2] = {G->k1, G->K1}, c2[2] = {G->k2, G->K2};
    for (int k = 0; k < 2; k++) {
        double Rp[18];
        segment_terms_c(l[3 * k], l[3 * k + 1], l[3 * k + 2], c1[k], c2[k], Rp, NULL);
        double *Rk = R[k];
        Rk[0] = Rp[0], Rk[1] = Rp[1], Rk[2] = Rp[2];
        Rk[3] = Rp[1], Rk[4] = Rp[3], Rk[5] = Rp[4];
        Rk[6] = -Rp[2], Rk[7] = -Rp[4], Rk[8] = Rp[5];
        p[k][0] = Rp[6], p[k][1] = Rp[7], p[k][2] = Rp[8];
        double Qp[3];
        mv(Q, p[k], Qp);
        P[0] = P[0] + Qp[0], P[1] = P[1] + Qp[1], P[2] = P[2] + Qp[2];
        double N[9];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                N[3 * i + j] = Q[3 * i] * Rk[j] + Q[3 * i + 1] * Rk[3 + j] + Q[3 * i + 2] * Rk[6 + j];
        memcpy(Q, N, sizeof Q);
    }
    PyObject *seg = PyList_New(2), *q = NULL, *pt = NULL;
    if (seg == NULL) return NULL;
    for (int k = 0; k < 2; k++) {
        PyObject *a = tuple_of(R[k], 9), *b = a ? tuple_of(p[k], 3) : NULL;
        PyObject *pair = b ? PyTuple_Pack(2, a, b) : NULL;
        Py_XDECREF(a);
        Py_XDECREF(b);
        if (pair == NULL) goto fail;
        PyList_SET_ITEM(seg, k, pair);
    }
    if ((q = tuple_of(Q, 9)) == NULL || (pt = tuple_of(P, 3)) == NULL) goto fail;
    return Py_BuildValue("(NNN)", seg, q, pt);
fail:
    Py_DECREF(seg);
    Py_XDECREF(q);
    return NULL;
}

/* m rows of n floats from a list of lists (or tuples). */
static int read_rows(PyObject *seq, double *J, Py_ssize_t *m, Py_ssize_t n, const char *name)
{
    Py_ssize_t k = seq_len(seq, name);
    if (k < 0) return -1;
    if (k != 3 && k != 5) {
        PyErr_Format(PyExc_ValueError, "%s: expected 3 or 5 Jacobian rows, got %zd", name, k);
        return -1;
    }
    for (Py_ssize_t i = 0; i < k; i++) {
        PyObject *row = PySequence_GetItem(seq, i);
        if (row == NULL) return -1;
        int rc = read_vec(row, J + n * i, n, name);
        Py_DECREF(row);
        if (rc < 0) return -1;
    }
    *m = k;
    return 0;
}

/* IK stage 2 (ik.limit_weights): limit_weights(rows, v, lengths, limits, previous_gradient) ->
 * (W⁻¹ diagonal, |∂H/∂x| per tube, l̇0, r, A) with limits the ik.LimitTerms tuple
 * (lower, inv_range, inv_weights, gain, centring_gain, home, zeros):
 *
 *   x_i = (l_i − l_min,i)/(l_max,i − l_min,i) clipped to [1e-6, 1 − 1e-6],
 *   |∂H/∂x_i| = |2x − 1|/(4x²(1 − x)²)           (H = Σ 1/(4x(1 − x)), Chan & Dubey 1995)
 *   W⁻¹_ii = 1/(w_i (1 + g |∂H/∂x_i|)) while |∂H/∂x_i| >= its previous value (none: always), else 1/w_i
 *   l̇0 = k_ns (l_home − l),   r = v − J l̇0,   A = J W⁻¹ Jᵀ (eq. 7), upper triangle row-major
 *
 * (6 floats for 3 task rows, 15 for 5). */
static PyObject *py_limit_weights(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double J[5 * MAX_TUBES], v[5], l[MAX_TUBES], lower[MAX_TUBES], ir[MAX_TUBES], iw[MAX_TUBES],
        home[MAX_TUBES], prev[MAX_TUBES], gain, kn;
    double winv[MAX_TUBES], grads[MAX_TUBES], l0[MAX_TUBES], r[5], A[15];
    Py_ssize_t m, n;
    if (check_nargs(nargs, 5, 5, "limit_weights") < 0) return NULL;
    PyObject *lim = args[3];
    if (!PyTuple_Check(lim) || PyTuple_GET_SIZE(lim) != 7)
        return PyErr_Format(PyExc_TypeError, "limits: expected an ik.LimitTerms, got %.100s",
                            Py_TYPE(lim)->tp_name);
    if ((n = seq_len(args[2], "lengths")) < 0) return NULL;
    if (n < 1 || n > MAX_TUBES)
        return PyErr_Format(PyExc_ValueError, "lengths: expected 1 to %d tubes, got %zd", MAX_TUBES, n);
    if (read_rows(args[0], J, &m, n, "rows") < 0 || read_vec(args[1], v, m, "v") < 0 ||
        read_vec(args[2], l, n, "lengths") < 0 || read_vec(PyTuple_GET_ITEM(lim, 0), lower, n, "limits.lower") < 0 ||
        read_vec(PyTuple_GET_ITEM(lim, 1), ir, n, "limits.inv_range") < 0 ||
        read_vec(PyTuple_GET_ITEM(lim, 2), iw, n, "limits.inv_weights") < 0 ||
        read_double(PyTuple_GET_ITEM(lim, 3), &gain, "limits.gain") < 0 ||
        read_double(PyTuple_GET_ITEM(lim, 4), &kn, "limits.centring_gain") < 0 ||
        read_vec(PyTuple_GET_ITEM(lim, 5), home, n, "limits.home") < 0)
        return NULL;
    if (args[4] == Py_None) {
        if (read_vec(PyTuple_GET_ITEM(lim, 6), prev, n, "limits.zeros") < 0) return NULL;
    } else if (read_vec(args[4], prev, n, "previous_gradient") < 0) {
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        double x = (l[i] - lower[i]) * ir[i];
        x = x < 1e-6 ? 1e-6 : (x > 0.999999 ? 0.999999 : x);
        double y = 1.0 - x;
        double gr = (2.0 * x - 1.0) / (4.0 * x * x * y * y);
        if (gr < 0.0) gr = -gr;
        grads[i] = gr;
        double w = iw[i];
        if (gr >= prev[i]) w = w / (1.0 + gain * gr);
        winv[i] = w;
        l0[i] = kn * (home[i] - l[i]);
    }
    /* r = v − J·l̇0 (the task velocity left for eq. 7 after the centring motion) */
    for (Py_ssize_t k = 0; k < m; k++) {
        double s = 0.0;
        for (Py_ssize_t i = 0; i < n; i++) s += J[n * k + i] * l0[i];
        r[k] = v[k] - s;
    }
    /* A = J W⁻¹ Jᵀ, A_jk = Σ_i J_ji W⁻¹_ii J_ki, upper triangle */
    Py_ssize_t na = m == 3 ? 6 : 15;
    memset(A, 0, sizeof A);
    for (Py_ssize_t i = 0; i < n; i++) {
        double w = winv[i], wj[5];
        for (Py_ssize_t j = 0; j < m; j++) wj[j] = w * J[n * j + i];
        Py_ssize_t q = 0;
        for (Py_ssize_t j = 0; j < m; j++)
            for (Py_ssize_t k = j; k < m; k++) A[q++] += wj[j] * J[n * k + i];
    }
    PyObject *o1 = list_of(winv, n), *o2 = list_of(grads, n), *o3 = list_of(l0, n), *o4 = list_of(r, m),
             *o5 = tuple_of(A, na);
    if (!o1 || !o2 || !o3 || !o4 || !o5) {
        Py_XDECREF(o1), Py_XDECREF(o2), Py_XDECREF(o3), Py_XDECREF(o4), Py_XDECREF(o5);
        return NULL;
    }
    return Py_BuildValue("(NNNNN)", o1, o2, o3, o4, o5);
}

/* IK stage 3's spectrum of the 5-DOF task: eigvals5(A) -> list of the 5 eigenvalues, ascending, of the
 * symmetric 5x5 given by its upper triangle A (15 floats). */
static PyObject *py_eigvals5(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double A[15], M[5][5], d[5];
    if (check_nargs(nargs, 1, 1, "eigvals5") < 0 || read_vec(args[0], A, 15, "A") < 0) return NULL;
    full5(A, M);
    if (jacobi5(M, d) < 0) {
        PyErr_SetString(PyExc_ArithmeticError, "eigvals5: Jacobi did not converge in 60 sweeps");
        return NULL;
    }
    return list_of(d, 5);
}

/* cholesky_solve5(A, lam2, r) -> y = (A + λ²I)⁻¹ r (5-tuple), or None if A + λ²I is not positive
 * definite. */
static PyObject *py_cholesky_solve5(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double A[15], lam2, r[5], y[5];
    if (check_nargs(nargs, 3, 3, "cholesky_solve5") < 0 || read_vec(args[0], A, 15, "A") < 0 ||
        read_double(args[1], &lam2, "lam2") < 0 || read_vec(args[2], r, 5, "r") < 0)
        return NULL;
    if (!cholesky_solve5_c(A, lam2, r, y)) Py_RETURN_NONE;
    return tuple_of(y, 5);
}

/* IK stage 4 of the 5-DOF task (ik.damped_solve with 5 task rows), eq. 7 with damping and the null-space
 * term: damped_solve5(A, lam2, rows, winv, l0, r) -> l̇ = l̇0 + W⁻¹Jᵀ y, y = (J W⁻¹ Jᵀ + λ²I)⁻¹ r
 * (list; y = 0, l̇ = l̇0, if A + λ²I is not positive definite). */
static PyObject *py_damped_solve5(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double A[15], lam2, r[5], y[5], J[5 * MAX_TUBES], winv[MAX_TUBES], l0[MAX_TUBES], out[MAX_TUBES];
    Py_ssize_t m, n;
    if (check_nargs(nargs, 6, 6, "damped_solve5") < 0 || read_vec(args[0], A, 15, "A") < 0 ||
        read_double(args[1], &lam2, "lam2") < 0)
        return NULL;
    if ((n = seq_len(args[3], "winv")) < 0) return NULL;
    if (n < 1 || n > MAX_TUBES)
        return PyErr_Format(PyExc_ValueError, "winv: expected 1 to %d tubes, got %zd", MAX_TUBES, n);
    if (read_rows(args[2], J, &m, n, "rows") < 0) return NULL;
    if (m != 5) return PyErr_Format(PyExc_ValueError, "rows: expected 5 Jacobian rows, got %zd", m);
    if (read_vec(args[3], winv, n, "winv") < 0 || read_vec(args[4], l0, n, "l0") < 0 ||
        read_vec(args[5], r, 5, "r") < 0)
        return NULL;
    if (!cholesky_solve5_c(A, lam2, r, y)) return list_of(l0, n);
    for (Py_ssize_t i = 0; i < n; i++)
        out[i] = l0[i] + winv[i] * (J[i] * y[0] + J[n + i] * y[1] + J[2 * n + i] * y[2] + J[3 * n + i] * y[3] +
                                    J[4 * n + i] * y[4]);
    return list_of(out, n);
}

static PyMethodDef methods[] = {
    {"sinc_terms", (PyCFunction)(void (*)(void))py_sinc_terms, METH_FASTCALL,
     "sinc_terms(t) -> (A, B, dA/dt, dB/dt): A = sin θ/θ, B = (1 − cos θ)/θ² for t = θ² (series near 0)."},
    {"segment_terms", (PyCFunction)(void (*)(void))py_segment_terms, METH_FASTCALL,
     "segment_terms(l1, l2, l3, c1, c2, rotation_derivatives=True) -> (Rp 18 floats, dR 12 floats or ()):\n"
     "eqs. 1-2 of one segment and the derivatives of eq. 2 in (θx, θy, s) (kinematics._segment_terms)."},
    {"tilt_gain", (PyCFunction)(void (*)(void))py_tilt_gain, METH_FASTCALL,
     "tilt_gain(ax, ay, az) -> g = φ/ρ of the tilt map (θx, θy) = g·(ax, ay)."},
    {"tilt_jacobian", (PyCFunction)(void (*)(void))py_tilt_jacobian, METH_FASTCALL,
     "tilt_jacobian(ax, ay, az) -> (θx, θy, T0, T1): the tilt and the rows of d(θx, θy)/da."},
    {"geometry_constants", (PyCFunction)(void (*)(void))py_geometry_constants, METH_FASTCALL,
     "geometry_constants(c1, c2, mount, offset) -> bytes: two_segment's per-geometry constants."},
    {"two_segment", (PyCFunction)(void (*)(void))py_two_segment, METH_FASTCALL,
     "two_segment(constants, lengths, with_tilt) -> (χ, J rows): eqs. 3-6 of two torsion-free segments,\n"
     "5 rows dχ/dl, or the 3 position rows without with_tilt."},
    {"two_segment_pose", (PyCFunction)(void (*)(void))py_two_segment_pose, METH_FASTCALL,
     "two_segment_pose(constants, lengths) -> χ: eqs. 3-4 of two torsion-free segments."},
    {"two_segment_frames", (PyCFunction)(void (*)(void))py_two_segment_frames, METH_FASTCALL,
     "two_segment_frames(constants, lengths) -> ([(R1, p1), (R2, p2)], R_tip, p_tip): eqs. 2-3 of two\n"
     "torsion-free segments, R row-major 9-tuples (kinematics.chain_frames)."},
    {"limit_weights", (PyCFunction)(void (*)(void))py_limit_weights, METH_FASTCALL,
     "limit_weights(rows, v, lengths, limits, previous_gradient) -> (winv, grads, l0, r, A): IK stage 2."},
    {"eigvals5", (PyCFunction)(void (*)(void))py_eigvals5, METH_FASTCALL,
     "eigvals5(A) -> ascending eigenvalues of the symmetric 5x5 given by its upper triangle (Jacobi)."},
    {"cholesky_solve5", (PyCFunction)(void (*)(void))py_cholesky_solve5, METH_FASTCALL,
     "cholesky_solve5(A, lam2, r) -> (A + lam2·I)⁻¹ r, or None if not positive definite."},
    {"damped_solve5", (PyCFunction)(void (*)(void))py_damped_solve5, METH_FASTCALL,
     "damped_solve5(A, lam2, rows, winv, l0, r) -> l0 + W⁻¹Jᵀ(A + lam2·I)⁻¹r: IK stage 4, 5 task rows."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "cbha_kinematics._kernel",
    "Compiled float kernels of the kinematics (eqs. 1-6) and of the IK step's stages (see _kernel.c).", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kernel(void)
{
    return PyModule_Create(&module);
}
