// Manifold surface nets with QEF vertex placement, batched over objects.
//
// Input (packed): per object b a dense SDF grid of its own size dims[b] = (X, Y, Z), stored C-order
// (x slowest) at values[offsets[b] ...]; sample (x, y, z) sits at origin[b] + (x, y, z) * voxel_size[b]
// in the object's coordinates. Negative = inside. Every object is padded with one layer of 'outside'
// (+voxel_size) so each surface is closed.
//
// Manifoldness: one vertex per cell is a 2-manifold exactly when no cell face has a diagonal sign
// pattern and no cell has two diagonally opposite corners of one sign with all others of the other.
// Those configurations are removed before meshing by turning the offending outside samples inside
// (a monotone, deterministic dilation by at most the affected samples; it never reaches the padding,
// so surfaces stay closed). Quads are emitted per sign-changing grid edge, outward (counter-clockwise
// seen from outside), split along the shorter diagonal.
//
// The per-element functions below are shared by surface_nets_cpu.cpp and surface_nets_cuda.cu so
// both produce the same meshes.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "common.h"

namespace fire3d {
namespace meshing {

struct GridBatch {
    const float* values;     // packed samples of all objects
    const int64_t* offsets;  // (B + 1) start of each object's samples
    const int32_t* dims;     // (B, 3)
    const float* origin;     // (B, 3)
    const float* voxel_size; // (B)
    int64_t count;           // B
};

struct MeshResult {
    std::vector<float> vertices;    // packed (sum V, 3)
    std::vector<int32_t> faces;     // packed (sum F, 3), indices local to each object
    std::vector<int64_t> vertex_offsets;  // (B + 1)
    std::vector<int64_t> face_offsets;    // (B + 1)
};

MeshResult surface_nets_cpu(const GridBatch& grids, Progress* progress);
#if defined(FIRE3D_WITH_CUDA)
MeshResult surface_nets_cuda(const GridBatch& grids, Progress* progress);
#endif

// ---- per-element logic shared by CPU and CUDA -------------------------------------------------

// Padded grid of size (px, py, pz) = dims + 2, C-order.
struct Padded {
    float* w;
    int px, py, pz;
    F3D_HD int64_t at(int i, int j, int k) const { return ((int64_t)i * py + j) * pz + k; }
    F3D_HD bool in_range(int i, int j, int k) const {
        return i >= 0 && j >= 0 && k >= 0 && i < px && j < py && k < pz;
    }
};

F3D_HD bool sn_inside(float v) { return v < 0.0f; }

F3D_HD float sn_padded_value(const float* src, int X, int Y, int Z, int i, int j, int k, float outside) {
    i -= 1; j -= 1; k -= 1;
    if (i < 0 || j < 0 || k < 0 || i >= X || j >= Y || k >= Z) return outside;
    float v = src[((int64_t)i * Y + j) * Z + k];
    return (v == v) ? v : outside;  // NaN counts as outside
}

// Sign at a padded index; anything beyond the padded array is outside.
F3D_HD bool sn_in(const Padded& g, int i, int j, int k) {
    return g.in_range(i, j, k) && sn_inside(g.w[g.at(i, j, k)]);
}

// Whether the outside sample (i, j, k) must become inside to remove an ambiguous configuration
// around it: a cell face with a diagonal pattern, or a cell whose two opposite corners are the only
// samples of one sign.
F3D_HD bool sn_needs_fill(const Padded& g, int i, int j, int k) {
    if (sn_in(g, i, j, k)) return false;
    // Every configuration below has an inside 6-neighbour of the sample: cheap early exit.
    if (!(sn_in(g, i - 1, j, k) || sn_in(g, i + 1, j, k) || sn_in(g, i, j - 1, k) || sn_in(g, i, j + 1, k) ||
          sn_in(g, i, j, k - 1) || sn_in(g, i, j, k + 1)))
        return false;
    // Faces: for each axis pair (a, b) the 4 faces in that plane that contain the sample.
    for (int plane = 0; plane < 3; ++plane) {
        for (int sa = -1; sa <= 1; sa += 2) {
            for (int sb = -1; sb <= 1; sb += 2) {
                int d1[3] = {0, 0, 0}, d2[3] = {0, 0, 0};
                d1[(plane + 1) % 3] = sa;
                d2[(plane + 2) % 3] = sb;
                // corners: p (outside), p+d1, p+d2, p+d1+d2: diagonal if p+d1+d2 outside, p+d1 and p+d2 inside
                if (!g.in_range(i + d1[0] + d2[0], j + d1[1] + d2[1], k + d1[2] + d2[2])) continue;
                bool a = sn_in(g, i + d1[0], j + d1[1], k + d1[2]);
                bool b = sn_in(g, i + d2[0], j + d2[1], k + d2[2]);
                bool c = sn_in(g, i + d1[0] + d2[0], j + d1[1] + d2[1], k + d1[2] + d2[2]);
                if (a && b && !c) return true;
            }
        }
    }
    // Cells: for each of the 8 cells containing the sample.
    for (int sx = -1; sx <= 1; sx += 2) {
        for (int sy = -1; sy <= 1; sy += 2) {
            for (int sz = -1; sz <= 1; sz += 2) {
                if (!g.in_range(i + sx, j + sy, k + sz)) continue;
                int n_in = 0;
                for (int c = 0; c < 8; ++c) {
                    n_in += sn_in(g, i + ((c & 1) ? sx : 0), j + ((c & 2) ? sy : 0), k + ((c & 4) ? sz : 0));
                }
                bool opposite_in = sn_in(g, i + sx, j + sy, k + sz);
                // six inside, the two outside ones opposite (this sample and its opposite)
                if (n_in == 6 && !opposite_in) return true;
                // two inside, opposite to each other, neither is this sample: fill the whole cell
                if (n_in == 2) {
                    for (int c = 1; c < 7; ++c) {
                        int o = 7 - c;
                        bool ci = sn_in(g, i + ((c & 1) ? sx : 0), j + ((c & 2) ? sy : 0), k + ((c & 4) ? sz : 0));
                        bool oi = sn_in(g, i + ((o & 1) ? sx : 0), j + ((o & 2) ? sy : 0), k + ((o & 4) ? sz : 0));
                        if (ci && oi) return true;
                    }
                }
            }
        }
    }
    return false;
}

F3D_HD int sn_cell_mask(const Padded& g, int i, int j, int k) {
    int m = 0;
    for (int c = 0; c < 8; ++c) {
        if (sn_inside(g.w[g.at(i + (c & 1), j + ((c >> 1) & 1), k + ((c >> 2) & 1))])) m |= 1 << c;
    }
    return m;
}

// Central-difference gradient at a sample (one-sided at the array border).
F3D_HD void sn_gradient(const Padded& g, int i, int j, int k, double out[3]) {
    int p[3] = {i, j, k};
    int n[3] = {g.px, g.py, g.pz};
    for (int a = 0; a < 3; ++a) {
        int lo[3] = {p[0], p[1], p[2]}, hi[3] = {p[0], p[1], p[2]};
        lo[a] = p[a] > 0 ? p[a] - 1 : p[a];
        hi[a] = p[a] < n[a] - 1 ? p[a] + 1 : p[a];
        double span = (double)(hi[a] - lo[a]);
        out[a] = span > 0 ? ((double)g.w[g.at(hi[0], hi[1], hi[2])] - (double)g.w[g.at(lo[0], lo[1], lo[2])]) / span : 0.0;
    }
}

// QEF vertex of cell (i, j, k) in padded grid units: minimise sum (n . (x - p))^2 over the edge
// crossings p with gradient normals n, regularised towards their mean, clamped to the cell's interior.
F3D_HD void sn_cell_vertex(const Padded& g, int i, int j, int k, float out[3]) {
    double ata[6] = {0, 0, 0, 0, 0, 0};  // xx xy xz yy yz zz
    double atb[3] = {0, 0, 0};
    double mass[3] = {0, 0, 0};
    double lo_p[3] = {1e30, 1e30, 1e30}, hi_p[3] = {-1e30, -1e30, -1e30};  // bounds of the crossings
    int count = 0;
    for (int axis = 0; axis < 3; ++axis) {
        for (int e = 0; e < 4; ++e) {
            int a0[3] = {i, j, k};
            a0[(axis + 1) % 3] += e & 1;
            a0[(axis + 2) % 3] += (e >> 1) & 1;
            int a1[3] = {a0[0], a0[1], a0[2]};
            a1[axis] += 1;
            float v0 = g.w[g.at(a0[0], a0[1], a0[2])];
            float v1 = g.w[g.at(a1[0], a1[1], a1[2])];
            if (sn_inside(v0) == sn_inside(v1)) continue;
            double t = (double)v0 / ((double)v0 - (double)v1);
            t = t < 0 ? 0 : (t > 1 ? 1 : t);
            double p[3] = {(double)a0[0], (double)a0[1], (double)a0[2]};
            p[axis] += t;
            for (int c = 0; c < 3; ++c) {
                lo_p[c] = p[c] < lo_p[c] ? p[c] : lo_p[c];
                hi_p[c] = p[c] > hi_p[c] ? p[c] : hi_p[c];
            }
            double g0[3], g1[3], nrm[3];
            sn_gradient(g, a0[0], a0[1], a0[2], g0);
            sn_gradient(g, a1[0], a1[1], a1[2], g1);
            double len2 = 0;
            for (int c = 0; c < 3; ++c) {
                nrm[c] = (1 - t) * g0[c] + t * g1[c];
                len2 += nrm[c] * nrm[c];
            }
            if (len2 > 1e-24) {
                double inv = 1.0 / sqrt(len2);
                for (int c = 0; c < 3; ++c) nrm[c] *= inv;
            } else {
                for (int c = 0; c < 3; ++c) nrm[c] = 0;
                nrm[axis] = 1;
            }
            double d = nrm[0] * p[0] + nrm[1] * p[1] + nrm[2] * p[2];
            ata[0] += nrm[0] * nrm[0]; ata[1] += nrm[0] * nrm[1]; ata[2] += nrm[0] * nrm[2];
            ata[3] += nrm[1] * nrm[1]; ata[4] += nrm[1] * nrm[2]; ata[5] += nrm[2] * nrm[2];
            for (int c = 0; c < 3; ++c) {
                atb[c] += nrm[c] * d;
                mass[c] += p[c];
            }
            ++count;
        }
    }
    for (int c = 0; c < 3; ++c) mass[c] /= (count > 0 ? count : 1);
    // Solve (A^T A + lambda I) y = A^T b - A^T A m, x = m + y.
    const double lambda = 0.05;
    double m00 = ata[0] + lambda, m01 = ata[1], m02 = ata[2], m11 = ata[3] + lambda, m12 = ata[4], m22 = ata[5] + lambda;
    double r[3] = {atb[0] - (ata[0] * mass[0] + ata[1] * mass[1] + ata[2] * mass[2]),
                   atb[1] - (ata[1] * mass[0] + ata[3] * mass[1] + ata[4] * mass[2]),
                   atb[2] - (ata[2] * mass[0] + ata[4] * mass[1] + ata[5] * mass[2])};
    double c00 = m11 * m22 - m12 * m12, c01 = m02 * m12 - m01 * m22, c02 = m01 * m12 - m02 * m11;
    double c11 = m00 * m22 - m02 * m02, c12 = m01 * m02 - m00 * m12, c22 = m00 * m11 - m01 * m01;
    double det = m00 * c00 + m01 * c01 + m02 * c02;
    double y[3] = {(c00 * r[0] + c01 * r[1] + c02 * r[2]) / det,
                   (c01 * r[0] + c11 * r[1] + c12 * r[2]) / det,
                   (c02 * r[0] + c12 * r[1] + c22 * r[2]) / det};
    int lo[3] = {i, j, k};
    for (int c = 0; c < 3; ++c) {
        double x = mass[c] + y[c];
        // Within the bounds of the crossings: where the gradient normals are degenerate (a sheet one
        // sample thick) the QEF minimum can lie a whole cell away from the surface, e.g. outside the
        // object's box although every crossing is inside it. Corners and edges lie within these bounds.
        x = x < lo_p[c] ? lo_p[c] : (x > hi_p[c] ? hi_p[c] : x);
        // Strictly inside the cell: vertices of neighbouring cells never coincide, so welding
        // the copies a UV unwrap makes along seams restores exactly this closed surface.
        const double inset = 1e-3;
        x = x < lo[c] + inset ? lo[c] + inset : (x > lo[c] + 1 - inset ? lo[c] + 1 - inset : x);
        out[c] = (float)x;
    }
}

// Number of quads (0..3) emitted by the three edges starting at sample (i, j, k) in +x, +y, +z.
F3D_HD int sn_edge_count(const Padded& g, int i, int j, int k) {
    bool s = sn_inside(g.w[g.at(i, j, k)]);
    int n = 0;
    if (i + 1 < g.px && sn_inside(g.w[g.at(i + 1, j, k)]) != s) ++n;
    if (j + 1 < g.py && sn_inside(g.w[g.at(i, j + 1, k)]) != s) ++n;
    if (k + 1 < g.pz && sn_inside(g.w[g.at(i, j, k + 1)]) != s) ++n;
    return n;
}

F3D_HD double sn_dist2(const float* v, int a, int b) {
    double dx = (double)v[3 * a] - v[3 * b], dy = (double)v[3 * a + 1] - v[3 * b + 1], dz = (double)v[3 * a + 2] - v[3 * b + 2];
    return dx * dx + dy * dy + dz * dz;
}

// Writes the triangles (2 per quad) of the sign-changing edges starting at sample (i, j, k).
// cell_vertex maps a cell index to its vertex id; verts are the (padded-grid unit) positions.
F3D_HD void sn_emit_quads(const Padded& g, int i, int j, int k, const int32_t* cell_vertex, const float* verts,
                          int32_t* tris) {
    const int cy = g.py - 1, cz = g.pz - 1;
    bool s = sn_inside(g.w[g.at(i, j, k)]);
    int p[3] = {i, j, k};
    int lim[3] = {g.px, g.py, g.pz};
    int out = 0;
    for (int axis = 0; axis < 3; ++axis) {
        int q[3] = {i, j, k};
        q[axis] += 1;
        if (q[axis] >= lim[axis]) continue;
        if (sn_inside(g.w[g.at(q[0], q[1], q[2])]) == s) continue;
        int b = (axis + 1) % 3, c = (axis + 2) % 3;
        // cells around the edge, counter-clockwise in the (b, c) plane seen from +axis
        const int ob[4] = {-1, 0, 0, -1};
        const int oc[4] = {-1, -1, 0, 0};
        int v[4];
        for (int n = 0; n < 4; ++n) {
            int cell[3] = {p[0], p[1], p[2]};
            cell[b] += ob[n];
            cell[c] += oc[n];
            v[n] = cell_vertex[((int64_t)cell[0] * cy + cell[1]) * cz + cell[2]];
        }
        if (!s) {  // inside at the far end: the surface faces -axis
            int t = v[1]; v[1] = v[3]; v[3] = t;
        }
        int32_t* o = tris + 6 * out;
        if (sn_dist2(verts, v[0], v[2]) <= sn_dist2(verts, v[1], v[3])) {
            o[0] = v[0]; o[1] = v[1]; o[2] = v[2]; o[3] = v[0]; o[4] = v[2]; o[5] = v[3];
        } else {
            o[0] = v[0]; o[1] = v[1]; o[2] = v[3]; o[3] = v[1]; o[4] = v[2]; o[5] = v[3];
        }
        ++out;
    }
}

}  // namespace meshing
}  // namespace fire3d
