/* Compiled kernel of the first preprocessing step: depth back-projection (with colour sampling).
 *
 * Plain C99 behind a thin CPython wrapper, like _fastgeom.c: arrays arrive through the buffer protocol
 * (C-contiguous, outputs preallocated by model/geometry/fastgeom.py), the GIL is released while
 * computing, and the results are bit for bit those of the numpy code in rgbd.py, because
 * every value is computed with the same IEEE operations in the same precision and order:
 * z = (float)raw / scale and x = ray_u * z in float32 (numpy's float32 ufuncs), range tests against the
 * float32 bounds, pixels in row-major order (np.nonzero's order), colour as float32(c) * float32(1/255).
 * (Voxel averaging stays in numpy: its vectorised passes beat a scalar C loop, measured.)
 * No expression may be contracted into an FMA: setup.py passes -ffp-contract=off, the pragma covers
 * clang. rgbd.py calls it only for what it reproduces (uint16 depth, a range from >= 0, colour absent
 * or uint8 of the depth's size) and runs its numpy code otherwise.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <stdint.h>

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#endif

#define INVALID_DEPTH 65535u

/* ---------------------------------------------------------------------------------------------- */
/* Back-projection                                                                                */
/* ---------------------------------------------------------------------------------------------- */

/* Every stride-th pixel (rows and columns from 0) of depth [h x w] with lo < z <= hi, z = raw / scale:
 * xyz [n x 3], pixels [n x 2] (u, v) and, with colour [h x w x channels] uint8, rgb [n x 3] in [0, 1].
 * Returns n. raw 0 and 65535 are invalid (z = 0, which no lo >= 0 keeps). */
static Py_ssize_t backproject_run(const uint16_t *depth, Py_ssize_t h, Py_ssize_t w, Py_ssize_t stride,
                                  float scale, const float *ray_u, const float *ray_v, float lo, float hi,
                                  const uint8_t *colour, Py_ssize_t channels, float *xyz, int32_t *pixels,
                                  float *rgb)
{
    const float to_unit = (float)(1.0 / 255.0);
    Py_ssize_t n = 0, u, v;
    for (v = 0; v < h; v += stride) {
        const uint16_t *row = depth + v * w;
        const float ry = ray_v[v];
        for (u = 0; u < w; u += stride) {
            const uint16_t raw = row[u];
            float z;
            if (raw == 0 || raw == INVALID_DEPTH) continue;
            z = (float)raw / scale;
            if (!(z > lo && z <= hi)) continue;
            xyz[3 * n] = ray_u[u] * z;
            xyz[3 * n + 1] = ry * z;
            xyz[3 * n + 2] = z;
            pixels[2 * n] = (int32_t)u;
            pixels[2 * n + 1] = (int32_t)v;
            if (colour) {
                const uint8_t *c = colour + (v * w + u) * channels;
                rgb[3 * n] = (float)c[0] * to_unit;
                rgb[3 * n + 1] = (float)c[1] * to_unit;
                rgb[3 * n + 2] = (float)c[2] * to_unit;
            }
            n++;
        }
    }
    return n;
}

/* ---------------------------------------------------------------------------------------------- */
/* CPython wrapper                                                                                */
/* ---------------------------------------------------------------------------------------------- */

/* A C-contiguous buffer of `count` (-1: any) items of struct format `code` and `size` bytes each. */
static int get_typed(PyObject *obj, Py_buffer *view, char code, Py_ssize_t size, Py_ssize_t count,
                     int writable, const char *name)
{
    const char *fmt;
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) != 0) return 0;
    fmt = view->format ? view->format : "B";
    if (*fmt == '<' || *fmt == '=' || *fmt == '@') fmt++;
    if (view->itemsize != size || fmt[0] != code || fmt[1] != '\0') {
        PyErr_Format(PyExc_TypeError, "%s must hold items of format '%c' (%zd bytes)", name, code, size);
        PyBuffer_Release(view);
        return 0;
    }
    if (count >= 0 && view->len != count * size) {
        PyErr_Format(PyExc_ValueError, "%s must hold %zd items, got %zd", name, count, view->len / size);
        PyBuffer_Release(view);
        return 0;
    }
    return 1;
}

PyDoc_STRVAR(backproject_doc,
             "backproject(depth, width, stride, scale, ray_u, ray_v, lo, hi, colour, channels, xyz, pixels, rgb)"
             " -> n\n\n"
             "depth [H x W] uint16 (W = width); ray_u [W], ray_v [H] float32; scale, lo, hi float32 values;\n"
             "colour [H x W x channels] uint8 or None; xyz [P x 3], rgb [P x 3] (or None) float32 and\n"
             "pixels [P x 2] int32 receive the n kept points, P = ceil(H / stride) * ceil(W / stride).");

static PyObject *py_backproject(PyObject *self, PyObject *args)
{
    PyObject *o_depth, *o_u, *o_v, *o_colour, *o_xyz, *o_pix, *o_rgb;
    Py_buffer b_depth, b_u, b_v, b_colour, b_xyz, b_pix, b_rgb;
    Py_ssize_t w, h, stride, channels, cap, n = 0;
    float scale, lo, hi;
    int have_colour, nb = 0;
    Py_buffer *held[7];
    (void)self;
    if (!PyArg_ParseTuple(args, "OnnfOOffOnOOO", &o_depth, &w, &stride, &scale, &o_u, &o_v, &lo, &hi, &o_colour,
                          &channels, &o_xyz, &o_pix, &o_rgb))
        return NULL;
    have_colour = o_colour != Py_None;
    if (w <= 0 || stride <= 0 || (have_colour && channels < 3) || (have_colour != (o_rgb != Py_None))) {
        PyErr_SetString(PyExc_ValueError, "need width > 0, stride > 0, colour and rgb together, channels >= 3");
        return NULL;
    }
    if (!get_typed(o_depth, &b_depth, 'H', 2, -1, 0, "depth")) return NULL;
    held[nb++] = &b_depth;
    h = b_depth.len / (2 * w);
    if (h * w * 2 != b_depth.len) {
        PyErr_SetString(PyExc_ValueError, "depth does not hold whole rows of `width` pixels");
        goto fail;
    }
    cap = ((h + stride - 1) / stride) * ((w + stride - 1) / stride);
    if (!get_typed(o_u, &b_u, 'f', 4, w, 0, "ray_u")) goto fail;
    held[nb++] = &b_u;
    if (!get_typed(o_v, &b_v, 'f', 4, h, 0, "ray_v")) goto fail;
    held[nb++] = &b_v;
    if (have_colour) {
        if (!get_typed(o_colour, &b_colour, 'B', 1, h * w * channels, 0, "colour")) goto fail;
        held[nb++] = &b_colour;
        if (!get_typed(o_rgb, &b_rgb, 'f', 4, 3 * cap, 1, "rgb")) goto fail;
        held[nb++] = &b_rgb;
    }
    if (!get_typed(o_xyz, &b_xyz, 'f', 4, 3 * cap, 1, "xyz")) goto fail;
    held[nb++] = &b_xyz;
    if (!get_typed(o_pix, &b_pix, 'i', 4, 2 * cap, 1, "pixels")) goto fail;
    held[nb++] = &b_pix;
    Py_BEGIN_ALLOW_THREADS n = backproject_run(
        (const uint16_t *)b_depth.buf, h, w, stride, scale, (const float *)b_u.buf, (const float *)b_v.buf, lo, hi,
        have_colour ? (const uint8_t *)b_colour.buf : NULL, channels, (float *)b_xyz.buf, (int32_t *)b_pix.buf,
        have_colour ? (float *)b_rgb.buf : NULL);
    Py_END_ALLOW_THREADS while (nb > 0) PyBuffer_Release(held[--nb]);
    return PyLong_FromSsize_t(n);
fail:
    while (nb > 0) PyBuffer_Release(held[--nb]);
    return NULL;
}

static PyMethodDef methods[] = {
    {"backproject", py_backproject, METH_VARARGS, backproject_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_fastcloud",
    "Compiled back-projection kernel of model.geometry (see fastgeom.py).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__fastcloud(void) { return PyModule_Create(&module); }
