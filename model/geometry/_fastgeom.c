/* Compiled kernels of the preprocessing pyramid: farthest point sampling and k-nearest-neighbour tables.
 *
 * Plain C99 behind a thin CPython wrapper. Arrays arrive through the buffer protocol (C-contiguous
 * float64 / int64, outputs preallocated by model/geometry/fastgeom.py), so the build needs neither
 * NumPy headers nor BLAS. The GIL is released while computing.
 *
 * Both kernels are defined by plain IEEE-754 double arithmetic that numpy's element-wise ufuncs
 * evaluate identically on any machine (no BLAS, no FMA), so the compiled and the numpy paths give the
 * same indices everywhere, not only where numpy's BLAS happens to round like this file:
 *  - fps() takes squared distances ((dx^2 + dy^2) + dz^2) and breaks ties like argmax (lowest index);
 *  - knn() orders neighbours by (squared distance ((dx^2 + dy^2) + dz^2), index).
 * No expression may be contracted into an FMA (that would change the bits): setup.py passes
 * -ffp-contract=off and the pragma below covers clang.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#endif

/* ---------------------------------------------------------------------------------------------- */
/* k nearest neighbours over a uniform grid                                                       */
/* ---------------------------------------------------------------------------------------------- */

typedef struct {
    double lo[3];
    double cell;
    Py_ssize_t dims[3];
    Py_ssize_t *start; /* [cells + 1] offsets into order/sorted */
    int64_t *order;    /* reference indices sorted by cell, ascending index within a cell */
    double *sorted;    /* their coordinates, in that order */
} Grid;

static void grid_free(Grid *g)
{
    free(g->start);
    free(g->order);
    free(g->sorted);
}

static Py_ssize_t clamp_cell(double v, double lo, double cell, Py_ssize_t dim)
{
    double f = floor((v - lo) / cell);
    if (!(f >= 0.0)) return 0; /* also NaN */
    if (f >= (double)(dim - 1)) return dim - 1;
    return (Py_ssize_t)f;
}

/* Cells sized so that a 3 x 3 x 3 block holds about k points at the cloud's mean density; at most
 * about 2N cells (points on surfaces fill few of them). Returns 0 on allocation failure. */
#ifndef CELL_DIV
#define CELL_DIV 3.0
#endif
static int grid_build(Grid *g, const double *ref, Py_ssize_t nref, Py_ssize_t k)
{
    double hi[3], vol = 1.0, cell;
    Py_ssize_t i, a, cells, *cursor, *cell_of;
    memset(g, 0, sizeof(*g));
    for (a = 0; a < 3; a++) g->lo[a] = hi[a] = ref[a];
    for (i = 1; i < nref; i++) {
        for (a = 0; a < 3; a++) {
            double v = ref[3 * i + a];
            if (v < g->lo[a]) g->lo[a] = v;
            if (v > hi[a]) hi[a] = v;
        }
    }
    {
        double ext_max = 0.0;
        for (a = 0; a < 3; a++) {
            double ext = hi[a] - g->lo[a];
            if (ext > ext_max) ext_max = ext;
        }
        if (!(ext_max > 0.0)) ext_max = 1.0;
        for (a = 0; a < 3; a++) {
            double ext = hi[a] - g->lo[a];
            /* flat axes still count with a sliver so the volume estimate stays positive */
            vol *= (ext > 1e-6 * ext_max) ? ext : 1e-6 * ext_max;
        }
        cell = cbrt(vol * (double)k / (double)nref) / CELL_DIV;
        if (!(cell > 0.0)) cell = ext_max;
        for (;;) {
            double total = 1.0;
            for (a = 0; a < 3; a++) total *= floor((hi[a] - g->lo[a]) / cell) + 1.0;
            if (total <= 2.0 * (double)nref + 64.0) break;
            cell *= 1.25;
        }
    }
    g->cell = cell;
    cells = 1;
    for (a = 0; a < 3; a++) {
        g->dims[a] = (Py_ssize_t)floor((hi[a] - g->lo[a]) / cell) + 1;
        cells *= g->dims[a];
    }
    g->start = (Py_ssize_t *)calloc((size_t)cells + 1, sizeof(Py_ssize_t));
    g->order = (int64_t *)malloc((size_t)nref * sizeof(int64_t));
    g->sorted = (double *)malloc((size_t)nref * 3 * sizeof(double));
    cell_of = (Py_ssize_t *)malloc((size_t)nref * sizeof(Py_ssize_t));
    cursor = (Py_ssize_t *)malloc((size_t)cells * sizeof(Py_ssize_t));
    if (!g->start || !g->order || !g->sorted || !cell_of || !cursor) {
        free(cell_of);
        free(cursor);
        grid_free(g);
        return 0;
    }
    for (i = 0; i < nref; i++) {
        Py_ssize_t cx = clamp_cell(ref[3 * i], g->lo[0], cell, g->dims[0]);
        Py_ssize_t cy = clamp_cell(ref[3 * i + 1], g->lo[1], cell, g->dims[1]);
        Py_ssize_t cz = clamp_cell(ref[3 * i + 2], g->lo[2], cell, g->dims[2]);
        cell_of[i] = (cx * g->dims[1] + cy) * g->dims[2] + cz;
        g->start[cell_of[i] + 1]++;
    }
    for (i = 0; i < cells; i++) g->start[i + 1] += g->start[i];
    memcpy(cursor, g->start, (size_t)cells * sizeof(Py_ssize_t));
    for (i = 0; i < nref; i++) { /* in index order: a stable counting sort */
        Py_ssize_t slot = cursor[cell_of[i]]++;
        g->order[slot] = (int64_t)i;
        memcpy(g->sorted + 3 * slot, ref + 3 * i, 3 * sizeof(double));
    }
    free(cell_of);
    free(cursor);
    return 1;
}

/* ---------------------------------------------------------------------------------------------- */
/* Farthest point sampling                                                                        */
/* ---------------------------------------------------------------------------------------------- */

/* FPS over points p [n x 3]. The squared distance of point j to the chosen point c is
 * ((dx * dx + dy * dy) + dz * dz) with d = p_j - c: the same IEEE operations, in the same order, as the
 * numpy loop of sampling.farthest_point_sampling, so both give the same bits on any machine (no BLAS,
 * no FMA). Ties (equal running minima at the argmax) go to the lowest index, as numpy's argmax.
 *
 * Only the points whose running minimum can change are visited: the points are binned in a grid, and
 * a cell is skipped when its box is farther from c than the largest running minimum inside it (plus a
 * margin far above the rounding of the distance). A skipped point's distance would have been larger
 * than its minimum, so every minimum, and the argmax (lowest index among equal maxima), are exactly
 * those of the full loop. */
static double gap(double v, double lo, double cell, Py_ssize_t index);

static void fps_loop(const Grid *g, const double *pts, double max_sq, Py_ssize_t total, Py_ssize_t n,
                     int64_t *chosen, double *min_dist, double *cell_max, int64_t *cell_arg)
{
    Py_ssize_t i, c, s, cells = g->dims[0] * g->dims[1] * g->dims[2], current = 0;
    for (s = 0; s < total; s++) min_dist[s] = INFINITY;
    for (c = 0; c < cells; c++) {
        cell_max[c] = INFINITY;
        cell_arg[c] = g->start[c] < g->start[c + 1] ? g->order[g->start[c]] : -1;
    }
    for (i = 0; i < n; i++) {
        const double c0 = pts[3 * current], c1 = pts[3 * current + 1], c2 = pts[3 * current + 2];
        const double slack = 1e-12 * (1.0 + max_sq);
        double best = -INFINITY;
        int64_t arg = -1;
        Py_ssize_t cx, cy, cz;
        chosen[i] = (int64_t)current;
        c = 0;
        for (cx = 0; cx < g->dims[0]; cx++) {
            double gx = gap(c0, g->lo[0], g->cell, cx);
            for (cy = 0; cy < g->dims[1]; cy++) {
                double gy = gap(c1, g->lo[1], g->cell, cy), gxy = gx * gx + gy * gy;
                for (cz = 0; cz < g->dims[2]; cz++, c++) {
                    double gz, m;
                    int64_t am;
                    if (cell_arg[c] < 0) continue;
                    gz = gap(c2, g->lo[2], g->cell, cz);
                    if (!(gxy + gz * gz > cell_max[c] + slack)) {
                        m = -INFINITY;
                        am = -1;
                        for (s = g->start[c]; s < g->start[c + 1]; s++) {
                            const double *p = g->sorted + 3 * s;
                            const double dx = p[0] - c0, dy = p[1] - c1, dz = p[2] - c2;
                            double v = min_dist[s], d = (dx * dx + dy * dy) + dz * dz;
                            if (d < v) v = d;
                            min_dist[s] = v;
                            if (v > m) { /* members ascend by index: first of equal maxima */
                                m = v;
                                am = g->order[s];
                            }
                        }
                        cell_max[c] = m;
                        cell_arg[c] = am;
                    }
                    if (cell_max[c] > best || (cell_max[c] == best && cell_arg[c] < arg)) {
                        best = cell_max[c];
                        arg = cell_arg[c];
                    }
                }
            }
        }
        current = (Py_ssize_t)arg;
    }
}

/* Distance from coordinate v to cell `index` of an axis (0 inside), shrunk a little so that rounding
 * in the binning can never make it exceed the true distance of a member. */
static double gap(double v, double lo, double cell, Py_ssize_t index)
{
    double a = lo + (double)index * cell, b = a + cell, d = 0.0;
    if (v < a) d = a - v;
    if (v > b) d = v - b;
    d -= 1e-9 * cell;
    return d > 0.0 ? d : 0.0;
}

/* Returns 0 on allocation failure. About 8 points per cell: few enough to skip most of the cloud once
 * the sampled points are dense, enough that scanning the cells costs little. min_dist is kept in the
 * grid's (cell-sorted) order. */
static int fps_run(const double *pts, Py_ssize_t total, Py_ssize_t n, int64_t *chosen)
{
    Grid g;
    Py_ssize_t cells, j, a;
    double *min_dist, *cell_max, max_sq = 0.0;
    int64_t *cell_arg;
    if (!grid_build(&g, pts, total, 8 * 27 < total ? 8 * 27 : total)) return 0;
    cells = g.dims[0] * g.dims[1] * g.dims[2];
    min_dist = (double *)malloc((size_t)total * sizeof(double));
    cell_max = (double *)malloc((size_t)cells * sizeof(double));
    cell_arg = (int64_t *)malloc((size_t)cells * sizeof(int64_t));
    if (!min_dist || !cell_max || !cell_arg) {
        free(min_dist);
        free(cell_max);
        free(cell_arg);
        grid_free(&g);
        return 0;
    }
    /* the squared extent of the cloud bounds every distance: the pruning margin's scale */
    for (a = 0; a < 3; a++) {
        double lo = pts[a], hi = pts[a];
        for (j = 1; j < total; j++) {
            double v = pts[3 * j + a];
            lo = v < lo ? v : lo;
            hi = v > hi ? v : hi;
        }
        max_sq += (hi - lo) * (hi - lo);
    }
    fps_loop(&g, pts, max_sq, total, n, chosen, min_dist, cell_max, cell_arg);
    free(min_dist);
    free(cell_max);
    free(cell_arg);
    grid_free(&g);
    return 1;
}

/* Per-query work space: every candidate's (distance, index), selection scratch and merge buffers. */
typedef struct {
    double *cd, *sd;
    int64_t *ci, *si;
    Py_ssize_t *cb, *count;
} Scratch;

static void scratch_free(Scratch *w)
{
    free(w->cd);
    free(w->sd);
    free(w->ci);
    free(w->si);
    free(w->cb);
    free(w->count);
}

static int scratch_alloc(Scratch *w, Py_ssize_t nref)
{
    size_t n = (size_t)nref + 1;
    w->cd = (double *)malloc(n * sizeof(double));
    w->sd = (double *)malloc(n * sizeof(double));
    w->ci = (int64_t *)malloc(n * sizeof(int64_t));
    w->si = (int64_t *)malloc(n * sizeof(int64_t));
    w->cb = (Py_ssize_t *)malloc(n * sizeof(Py_ssize_t));
    w->count = (Py_ssize_t *)malloc(2 * n * sizeof(Py_ssize_t));
    if (!w->cd || !w->sd || !w->ci || !w->si || !w->cb || !w->count) {
        scratch_free(w);
        return 0;
    }
    return 1;
}

/* The k smallest candidates (cd, ci)[0..n) by (distance, index) into (sd, si)[0..k), among those with
 * distance < limit (at least k of them): a counting sort into buckets of equal width in distance (the
 * map is monotonic, so buckets are in distance order and equal distances share one), only as far as
 * the bucket holding the k-th, then an insertion sort inside each (they hold about one pair). Squared
 * distances of points on surfaces are spread about evenly, and this avoids the mispredicted branches of
 * comparison sorts. */
static void bucket_sort_first(Scratch *w, Py_ssize_t n, Py_ssize_t k, double limit)
{
    Py_ssize_t i, b, nb, last, total, *count = w->count;
    double scale;
    nb = 2 * k; /* w->count holds 2 * nref + 2 entries */
    scale = (double)nb / limit;
    memset(count, 0, (size_t)(nb + 1) * sizeof(Py_ssize_t));
    for (i = 0; i < n; i++) {
        /* select-style arithmetic rather than branches: about half the candidates lie past the limit,
         * in no predictable order */
        double d = w->cd[i], x = d * scale;
        Py_ssize_t bucket;
        x = x < (double)nb ? x : (double)nb;
        bucket = (Py_ssize_t)x;
        bucket = bucket < nb ? bucket : nb - 1;
        bucket = d < limit ? bucket : nb;
        w->cb[i] = bucket;
        count[bucket]++;
    }
    /* buckets 0..last hold at least k pairs */
    total = 0;
    for (last = 0; last < nb; last++) {
        total += count[last];
        if (total >= k) break;
    }
    /* starts of buckets 0..last, then scatter */
    total = 0;
    for (b = 0; b <= last; b++) {
        Py_ssize_t c = count[b];
        count[b] = total;
        total += c;
    }
    for (i = 0; i < n; i++) {
        Py_ssize_t bucket = w->cb[i];
        if (bucket <= last) {
            Py_ssize_t slot = count[bucket]++;
            w->sd[slot] = w->cd[i];
            w->si[slot] = w->ci[i];
        }
    }
    /* count[b] is now the end of bucket b: sort each bucket by (distance, index) */
    {
        Py_ssize_t begin = 0;
        for (b = 0; b <= last; b++) {
            Py_ssize_t end = count[b], x, y;
            for (x = begin + 1; x < end; x++) {
                double d = w->sd[x];
                int64_t idx = w->si[x];
                for (y = x; y > begin && (w->sd[y - 1] > d || (w->sd[y - 1] == d && w->si[y - 1] > idx)); y--) {
                    w->sd[y] = w->sd[y - 1];
                    w->si[y] = w->si[y - 1];
                }
                w->sd[y] = d;
                w->si[y] = idx;
            }
            begin = end;
        }
    }
}

/* Append cell c's points (but `skip`) with their squared distances to q. */
static Py_ssize_t scan_cell(const Grid *g, Py_ssize_t c, const double *q, int64_t skip, double *cd,
                            int64_t *ci, Py_ssize_t n)
{
    Py_ssize_t s;
    for (s = g->start[c]; s < g->start[c + 1]; s++) {
        const double *p = g->sorted + 3 * s;
        double dx = q[0] - p[0], dy = q[1] - p[1], dz = q[2] - p[2];
        cd[n] = (dx * dx + dy * dy) + dz * dz;
        ci[n] = g->order[s];
        n += g->order[s] != skip;
    }
    return n;
}

/* The k nearest references of query q, skipping index `skip` (-1: none): gather candidates ring by ring
 * of cells until k of them are closer than any unvisited cell can be, then sort the first k. */
static void knn_one(const Grid *g, const double *q, int64_t skip, Py_ssize_t k, Scratch *w, int64_t *out,
                    double *dist_out)
{
    Py_ssize_t cc[3], a, r, n = 0, max_r = 0, i;
    double margin = INFINITY, limit = INFINITY;
    for (a = 0; a < 3; a++) {
        double lo_face, hi_face, m;
        cc[a] = clamp_cell(q[a], g->lo[a], g->cell, g->dims[a]);
        lo_face = q[a] - (g->lo[a] + (double)cc[a] * g->cell);
        hi_face = (g->lo[a] + (double)(cc[a] + 1) * g->cell) - q[a];
        m = lo_face < hi_face ? lo_face : hi_face;
        if (!(m > 0.0)) m = 0.0;
        if (m < margin) margin = m;
        if (cc[a] > max_r) max_r = cc[a];
        if (g->dims[a] - 1 - cc[a] > max_r) max_r = g->dims[a] - 1 - cc[a];
    }
    for (r = 0; r <= max_r; r++) {
        Py_ssize_t x, y, z;
        for (x = cc[0] - r; x <= cc[0] + r; x++) {
            int edge_x = (x == cc[0] - r || x == cc[0] + r);
            if (x < 0 || x >= g->dims[0]) continue;
            for (y = cc[1] - r; y <= cc[1] + r; y++) {
                int edge_y = edge_x || (y == cc[1] - r || y == cc[1] + r);
                Py_ssize_t base;
                if (y < 0 || y >= g->dims[1]) continue;
                base = (x * g->dims[1] + y) * g->dims[2];
                if (edge_y) {
                    for (z = cc[2] - r; z <= cc[2] + r; z++) {
                        if (z < 0 || z >= g->dims[2]) continue;
                        n = scan_cell(g, base + z, q, skip, w->cd, w->ci, n);
                    }
                } else { /* interior of the shell in x and y: only its two z faces */
                    z = cc[2] - r;
                    if (z >= 0) n = scan_cell(g, base + z, q, skip, w->cd, w->ci, n);
                    z = cc[2] + r;
                    if (z < g->dims[2]) n = scan_cell(g, base + z, q, skip, w->cd, w->ci, n);
                }
            }
        }
        if (n >= k) {
            /* Every unvisited point lies at least r * cell + margin away. Stop once k candidates are
             * clearly closer than that (a small relative slack absorbs rounding): a farther ring can
             * then hold neither a closer point nor an equally distant one of lower index. */
            double bound = (double)r * g->cell + margin;
            Py_ssize_t closer = 0;
            limit = bound * bound * (1.0 - 1e-9);
            for (i = 0; i < n; i++) closer += w->cd[i] < limit;
            if (closer >= k) break;
        }
    }
    if (r > max_r) { /* every cell was visited: all candidates count */
        limit = 0.0;
        for (i = 0; i < n; i++) limit = w->cd[i] > limit ? w->cd[i] : limit;
        limit = limit * 2.0 + 1.0;
    }
    bucket_sort_first(w, n, k, limit);
    memcpy(out, w->si, (size_t)k * sizeof(int64_t));
    if (dist_out) memcpy(dist_out, w->sd, (size_t)k * sizeof(double));
}

/* ---------------------------------------------------------------------------------------------- */
/* CPython wrapper                                                                                */
/* ---------------------------------------------------------------------------------------------- */

/* A C-contiguous buffer of `count` 8-byte items of kind 'd' (float64) or 'i' (int64). */
static int get_buffer(PyObject *obj, Py_buffer *view, char kind, Py_ssize_t count, int writable,
                      const char *name)
{
    const char *fmt;
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) != 0) return 0;
    fmt = view->format ? view->format : "B";
    if (*fmt == '<' || *fmt == '=' || *fmt == '@') fmt++;
    if (view->itemsize != 8 || fmt[1] != '\0' ||
        (kind == 'd' ? *fmt != 'd' : (*fmt != 'q' && *fmt != 'l'))) {
        PyErr_Format(PyExc_TypeError, "%s must be %s", name, kind == 'd' ? "float64" : "int64");
        PyBuffer_Release(view);
        return 0;
    }
    if (view->len != count * 8) {
        PyErr_Format(PyExc_ValueError, "%s must hold %zd items, got %zd", name, count, view->len / 8);
        PyBuffer_Release(view);
        return 0;
    }
    return 1;
}

PyDoc_STRVAR(fps_doc,
             "fps(points, out) -> None\n\n"
             "Farthest point sampling: points [N x 3] float64, out [n] int64 receives the chosen indices\n"
             "(start 0, squared distances ((dx^2 + dy^2) + dz^2), lowest index on ties).");

static PyObject *py_fps(PyObject *self, PyObject *args)
{
    PyObject *o_pts, *o_out;
    Py_buffer b_pts, b_out;
    Py_ssize_t total, n;
    (void)self;
    if (!PyArg_ParseTuple(args, "OO", &o_pts, &o_out)) return NULL;
    if (PyObject_GetBuffer(o_pts, &b_pts, PyBUF_C_CONTIGUOUS) != 0) return NULL;
    total = b_pts.len / 24;
    PyBuffer_Release(&b_pts);
    if (!get_buffer(o_pts, &b_pts, 'd', 3 * total, 0, "points")) return NULL;
    if (PyObject_GetBuffer(o_out, &b_out, PyBUF_C_CONTIGUOUS) != 0) {
        PyBuffer_Release(&b_pts);
        return NULL;
    }
    n = b_out.len / 8;
    PyBuffer_Release(&b_out);
    if (!get_buffer(o_out, &b_out, 'i', n, 1, "out")) {
        PyBuffer_Release(&b_pts);
        return NULL;
    }
    if (!(0 < n && n <= total)) {
        PyErr_Format(PyExc_ValueError, "cannot sample %zd points from %zd", n, total);
        goto fail;
    }
    {
        int ok;
        Py_BEGIN_ALLOW_THREADS ok = fps_run((const double *)b_pts.buf, total, n, (int64_t *)b_out.buf);
        Py_END_ALLOW_THREADS if (!ok)
        {
            PyErr_NoMemory();
            goto fail;
        }
    }
    PyBuffer_Release(&b_pts);
    PyBuffer_Release(&b_out);
    Py_RETURN_NONE;
fail:
    PyBuffer_Release(&b_pts);
    PyBuffer_Release(&b_out);
    return NULL;
}

PyDoc_STRVAR(knn_doc,
             "knn(query, reference, k, skip, out, dist) -> None\n\n"
             "query [M x 3] and reference [N x 3] float64; skip [M] int64 (a reference index to leave out\n"
             "per query, -1 for none) or None; out [M x k] int64 receives the k nearest reference indices,\n"
             "ascending (squared distance, index); dist [M x k] float64 (or None) their squared distances.");

static PyObject *py_knn(PyObject *self, PyObject *args)
{
    PyObject *o_q, *o_r, *o_skip, *o_out, *o_dist;
    Py_buffer b_q, b_r, b_skip, b_out, b_dist;
    Py_ssize_t k, m, nref, i;
    int have_skip, have_dist, ok = 1;
    Grid grid;
    Scratch work;
    (void)self;
    if (!PyArg_ParseTuple(args, "OOnOOO", &o_q, &o_r, &k, &o_skip, &o_out, &o_dist)) return NULL;
    have_skip = o_skip != Py_None;
    have_dist = o_dist != Py_None;
    if (PyObject_GetBuffer(o_q, &b_q, PyBUF_C_CONTIGUOUS) != 0) return NULL;
    m = b_q.len / 24;
    PyBuffer_Release(&b_q);
    if (PyObject_GetBuffer(o_r, &b_r, PyBUF_C_CONTIGUOUS) != 0) return NULL;
    nref = b_r.len / 24;
    PyBuffer_Release(&b_r);
    if (k <= 0 || k > nref - (have_skip ? 1 : 0)) {
        PyErr_Format(PyExc_ValueError, "k=%zd does not fit %zd reference points", k, nref);
        return NULL;
    }
    if (!get_buffer(o_q, &b_q, 'd', 3 * m, 0, "query")) return NULL;
    if (!get_buffer(o_r, &b_r, 'd', 3 * nref, 0, "reference")) {
        PyBuffer_Release(&b_q);
        return NULL;
    }
    if (have_skip && !get_buffer(o_skip, &b_skip, 'i', m, 0, "skip")) {
        PyBuffer_Release(&b_q);
        PyBuffer_Release(&b_r);
        return NULL;
    }
    if (!get_buffer(o_out, &b_out, 'i', m * k, 1, "out")) {
        PyBuffer_Release(&b_q);
        PyBuffer_Release(&b_r);
        if (have_skip) PyBuffer_Release(&b_skip);
        return NULL;
    }
    if (have_dist && !get_buffer(o_dist, &b_dist, 'd', m * k, 1, "dist")) {
        PyBuffer_Release(&b_q);
        PyBuffer_Release(&b_r);
        if (have_skip) PyBuffer_Release(&b_skip);
        PyBuffer_Release(&b_out);
        return NULL;
    }
    if (!scratch_alloc(&work, nref)) {
        ok = 0;
    } else if (!grid_build(&grid, (const double *)b_r.buf, nref, k)) {
        scratch_free(&work);
        ok = 0;
    }
    if (ok) {
        const double *q = (const double *)b_q.buf;
        const int64_t *skip = have_skip ? (const int64_t *)b_skip.buf : NULL;
        int64_t *out = (int64_t *)b_out.buf;
        double *dist = have_dist ? (double *)b_dist.buf : NULL;
        Py_BEGIN_ALLOW_THREADS for (i = 0; i < m; i++)
        {
            knn_one(&grid, q + 3 * i, skip ? skip[i] : -1, k, &work, out + i * k, dist ? dist + i * k : NULL);
        }
        Py_END_ALLOW_THREADS grid_free(&grid);
        scratch_free(&work);
    }
    PyBuffer_Release(&b_q);
    PyBuffer_Release(&b_r);
    if (have_skip) PyBuffer_Release(&b_skip);
    PyBuffer_Release(&b_out);
    if (have_dist) PyBuffer_Release(&b_dist);
    if (!ok) return PyErr_NoMemory();
    Py_RETURN_NONE;
}

/* ---------------------------------------------------------------------------------------------- */
/* PCA normals                                                                                    */
/* ---------------------------------------------------------------------------------------------- */

/* The normal at each centre from its k neighbours: the covariance of the neighbourhood (mean removed)
 * and its smallest eigenvector in the closed form of normals.smallest_eigenvectors (trigonometric
 * solution of the characteristic cubic, then the longest of three cross products of rows of
 * cov - lambda I), flipped to face the viewpoint. Rows where that form is ill-conditioned are flagged
 * and left for numpy's eigh (normals.py), as the numpy path does. Same operations as numpy's up to
 * summation order, so results agree to rounding (~1e-15), not bit for bit. */
static void normal_one(const double *pts, const int64_t *nbr, Py_ssize_t k, const double *view, double *out,
                       int8_t *unstable, double *cov_out)
{
    double mx = 0.0, my = 0.0, mz = 0.0, c[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    double a, b, cc, d, e, f, mean, off, spread, safe, b00, b11, b22, b01, b12, b02, det, angle, smallest;
    double r[3][3], cr[3][3], sq[3], best_sq, scale, nrm;
    Py_ssize_t j, best, t;
    for (j = 0; j < k; j++) {
        const double *p = pts + 3 * nbr[j];
        mx += p[0];
        my += p[1];
        mz += p[2];
    }
    mx /= (double)k;
    my /= (double)k;
    mz /= (double)k;
    for (j = 0; j < k; j++) {
        const double *p = pts + 3 * nbr[j];
        double x = p[0] - mx, y = p[1] - my, z = p[2] - mz;
        c[0] += x * x;
        c[1] += y * y;
        c[2] += z * z;
        c[3] += x * y;
        c[4] += y * z;
        c[5] += x * z;
    }
    a = c[0], b = c[1], cc = c[2], d = c[3], e = c[4], f = c[5];
    cov_out[0] = a, cov_out[1] = d, cov_out[2] = f;
    cov_out[3] = d, cov_out[4] = b, cov_out[5] = e;
    cov_out[6] = f, cov_out[7] = e, cov_out[8] = cc;
    mean = (a + b + cc) / 3.0;
    off = d * d + e * e + f * f;
    spread = sqrt(((a - mean) * (a - mean) + (b - mean) * (b - mean) + (cc - mean) * (cc - mean) + 2.0 * off) / 6.0);
    safe = spread > 0.0 ? spread : 1.0;
    b00 = (a - mean) / safe, b11 = (b - mean) / safe, b22 = (cc - mean) / safe;
    b01 = d / safe, b12 = e / safe, b02 = f / safe;
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02);
    det /= 2.0;
    if (det < -1.0) det = -1.0;
    if (det > 1.0) det = 1.0;
    angle = acos(det) / 3.0;
    smallest = mean + 2.0 * spread * cos(angle + 2.0 * 3.14159265358979323846 / 3.0);
    for (t = 0; t < 9; t++) r[t / 3][t % 3] = cov_out[t] - (t / 3 == t % 3 ? smallest : 0.0);
    /* rows 0x1, 0x2, 1x2 */
    {
        const int pa[3] = {0, 0, 1}, pb[3] = {1, 2, 2};
        for (t = 0; t < 3; t++) {
            const double *u = r[pa[t]], *v = r[pb[t]];
            cr[t][0] = u[1] * v[2] - u[2] * v[1];
            cr[t][1] = u[2] * v[0] - u[0] * v[2];
            cr[t][2] = u[0] * v[1] - u[1] * v[0];
            sq[t] = cr[t][0] * cr[t][0] + cr[t][1] * cr[t][1] + cr[t][2] * cr[t][2];
        }
    }
    best = 0;
    for (t = 1; t < 3; t++)
        if (sq[t] > sq[best]) best = t; /* first of equal maxima, as argmax */
    best_sq = sq[best];
    scale = 0.0;
    for (t = 0; t < 9; t++) scale = fabs(cov_out[t]) > scale ? fabs(cov_out[t]) : scale;
    if (scale < 2.2250738585072014e-308) scale = 2.2250738585072014e-308;
    *unstable = best_sq <= (1e-4 * scale * scale) * (1e-4 * scale * scale);
    nrm = sqrt(*unstable ? 1.0 : best_sq);
    out[0] = cr[best][0] / nrm;
    out[1] = cr[best][1] / nrm;
    out[2] = cr[best][2] / nrm;
    /* view is the viewpoint minus the centre: the normal faces it */
    if (out[0] * view[0] + out[1] * view[1] + out[2] * view[2] < 0.0) {
        out[0] = -out[0];
        out[1] = -out[1];
        out[2] = -out[2];
    }
}

PyDoc_STRVAR(normals_doc,
             "normals(points, centres, nbr, viewpoint, out, unstable, cov) -> None\n\n"
             "points [N x 3] float64, centres [M x 3] float64, nbr [M x k] int64 neighbour indices into points,\n"
             "viewpoint [3] float64; out [M x 3] float64 receives unit normals facing the viewpoint, unstable\n"
             "[M] int8 flags rows for numpy's eigh, cov [M x 9] float64 receives the covariances.");

static PyObject *py_normals(PyObject *self, PyObject *args)
{
    PyObject *o_p, *o_c, *o_n, *o_v, *o_out, *o_u, *o_cov;
    Py_buffer b_p, b_c, b_n, b_v, b_out, b_u, b_cov;
    Py_ssize_t n, m, k, i;
    (void)self;
    if (!PyArg_ParseTuple(args, "OOOOOOO", &o_p, &o_c, &o_n, &o_v, &o_out, &o_u, &o_cov)) return NULL;
    if (PyObject_GetBuffer(o_p, &b_p, PyBUF_C_CONTIGUOUS) != 0) return NULL;
    n = b_p.len / 24;
    PyBuffer_Release(&b_p);
    if (PyObject_GetBuffer(o_c, &b_c, PyBUF_C_CONTIGUOUS) != 0) return NULL;
    m = b_c.len / 24;
    PyBuffer_Release(&b_c);
    if (PyObject_GetBuffer(o_n, &b_n, PyBUF_C_CONTIGUOUS) != 0) return NULL;
    k = m > 0 ? b_n.len / 8 / m : 0;
    PyBuffer_Release(&b_n);
    if (m <= 0 || k <= 0) {
        PyErr_SetString(PyExc_ValueError, "normals needs at least one centre and one neighbour");
        return NULL;
    }
    if (!get_buffer(o_p, &b_p, 'd', 3 * n, 0, "points")) return NULL;
    if (!get_buffer(o_c, &b_c, 'd', 3 * m, 0, "centres")) goto fail_p;
    if (!get_buffer(o_n, &b_n, 'i', m * k, 0, "nbr")) goto fail_c;
    if (!get_buffer(o_v, &b_v, 'd', 3, 0, "viewpoint")) goto fail_n;
    if (!get_buffer(o_out, &b_out, 'd', 3 * m, 1, "out")) goto fail_v;
    if (!get_buffer(o_cov, &b_cov, 'd', 9 * m, 1, "cov")) goto fail_out;
    if (PyObject_GetBuffer(o_u, &b_u, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) != 0) goto fail_cov;
    if (b_u.len != m || b_u.itemsize != 1) {
        PyErr_SetString(PyExc_ValueError, "unstable must be [M] int8");
        PyBuffer_Release(&b_u);
        goto fail_cov;
    }
    {
        const double *pts = (const double *)b_p.buf, *cen = (const double *)b_c.buf;
        const double *vp = (const double *)b_v.buf;
        const int64_t *nbr = (const int64_t *)b_n.buf;
        int bad = 0;
        for (i = 0; i < m * k && !bad; i++) bad = nbr[i] < 0 || nbr[i] >= n;
        if (bad) {
            PyErr_SetString(PyExc_IndexError, "nbr holds an index outside points");
            PyBuffer_Release(&b_u);
            goto fail_cov;
        }
        Py_BEGIN_ALLOW_THREADS for (i = 0; i < m; i++)
        {
            double to[3];
            to[0] = vp[0] - cen[3 * i];
            to[1] = vp[1] - cen[3 * i + 1];
            to[2] = vp[2] - cen[3 * i + 2];
            normal_one(pts, nbr + i * k, k, to, (double *)b_out.buf + 3 * i, (int8_t *)b_u.buf + i,
                       (double *)b_cov.buf + 9 * i);
        }
        Py_END_ALLOW_THREADS
    }
    PyBuffer_Release(&b_u);
    PyBuffer_Release(&b_cov);
    PyBuffer_Release(&b_out);
    PyBuffer_Release(&b_v);
    PyBuffer_Release(&b_n);
    PyBuffer_Release(&b_c);
    PyBuffer_Release(&b_p);
    Py_RETURN_NONE;
fail_cov:
    PyBuffer_Release(&b_cov);
fail_out:
    PyBuffer_Release(&b_out);
fail_v:
    PyBuffer_Release(&b_v);
fail_n:
    PyBuffer_Release(&b_n);
fail_c:
    PyBuffer_Release(&b_c);
fail_p:
    PyBuffer_Release(&b_p);
    return NULL;
}

static PyMethodDef methods[] = {
    {"fps", py_fps, METH_VARARGS, fps_doc},
    {"knn", py_knn, METH_VARARGS, knn_doc},
    {"normals", py_normals, METH_VARARGS, normals_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_fastgeom", "Compiled FPS, kNN and PCA-normal kernels of model.geometry (see fastgeom.py).",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__fastgeom(void) { return PyModule_Create(&module); }
