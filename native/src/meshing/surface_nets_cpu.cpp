// CPU (OpenMP) surface nets: with at least as many objects as threads, one object per thread (no
// barriers between the short steps of small grids); otherwise objects one after another, the samples
// of each in parallel. Every step's result is independent of the thread count, so both give the same meshes.
#include <omp.h>

#include <algorithm>
#include <utility>
#include <vector>

#include "meshing/surface_nets.h"

namespace fire3d {
namespace meshing {

namespace {

struct ObjectMesh {
    std::vector<float> vertices;
    std::vector<int32_t> faces;
};

ObjectMesh mesh_one(const float* src, int X, int Y, int Z, const float* origin, float voxel_size, bool parallel) {
    const int px = X + 2, py = Y + 2, pz = Z + 2;
    const int64_t n_samples = (int64_t)px * py * pz;
    std::vector<float> a(n_samples);
    const float outside = voxel_size > 0 ? voxel_size : 1.0f;
    const float fill = -1e-3f * outside;

#pragma omp parallel for schedule(static) if (parallel)
    for (int i = 0; i < px; ++i)
        for (int j = 0; j < py; ++j)
            for (int k = 0; k < pz; ++k) a[((int64_t)i * py + j) * pz + k] = sn_padded_value(src, X, Y, Z, i, j, k, outside);

    // Remove ambiguous configurations (Jacobi sweeps until nothing changes; monotone, so it ends).
    // The first sweep visits every sample; later ones only the 3×3×3 neighbourhoods of the samples
    // the previous sweep filled: sn_needs_fill reads nothing beyond a sample's 26 neighbours, so
    // elsewhere the previous sweep's answer (no fill) still holds. The result is that of full sweeps.
    std::vector<int64_t> filled;
    {
        Padded g{a.data(), px, py, pz};
        std::vector<char> fix(n_samples, 0);
#pragma omp parallel for schedule(static) if (parallel)
        for (int i = 0; i < px; ++i)
            for (int j = 0; j < py; ++j)
                for (int k = 0; k < pz; ++k) fix[g.at(i, j, k)] = sn_needs_fill(g, i, j, k) ? 1 : 0;
        for (int64_t idx = 0; idx < n_samples; ++idx)
            if (fix[idx]) filled.push_back(idx);
    }
    std::vector<char> queued(n_samples, 0);
    std::vector<int64_t> candidates, fills;
    while (!filled.empty()) {
        for (int64_t idx : filled) a[idx] = fill;
        candidates.clear();
        for (int64_t idx : filled) {
            const int i = (int)(idx / ((int64_t)py * pz)), j = (int)(idx / pz % py), k = (int)(idx % pz);
            for (int di = -1; di <= 1; ++di)
                for (int dj = -1; dj <= 1; ++dj)
                    for (int dk = -1; dk <= 1; ++dk) {
                        const int ii = i + di, jj = j + dj, kk = k + dk;
                        if (ii < 0 || jj < 0 || kk < 0 || ii >= px || jj >= py || kk >= pz) continue;
                        const int64_t n = ((int64_t)ii * py + jj) * pz + kk;
                        if (!queued[n]) {
                            queued[n] = 1;
                            candidates.push_back(n);
                        }
                    }
        }
        Padded g{a.data(), px, py, pz};
        fills.clear();
        for (int64_t n : candidates) {  // every test reads the sweep's starting state: a Jacobi sweep
            queued[n] = 0;
            if (sn_needs_fill(g, (int)(n / ((int64_t)py * pz)), (int)(n / pz % py), (int)(n % pz))) fills.push_back(n);
        }
        filled.swap(fills);
    }
    Padded g{a.data(), px, py, pz};

    // One vertex per cell with a sign change, numbered in cell order.
    const int cx = px - 1, cy = py - 1, cz = pz - 1;
    const int64_t n_cells = (int64_t)cx * cy * cz;
    std::vector<int32_t> cell_vertex(n_cells);
#pragma omp parallel for schedule(static) if (parallel)
    for (int i = 0; i < cx; ++i)
        for (int j = 0; j < cy; ++j)
            for (int k = 0; k < cz; ++k) {
                int m = sn_cell_mask(g, i, j, k);
                cell_vertex[((int64_t)i * cy + j) * cz + k] = (m != 0 && m != 255) ? 1 : 0;
            }
    int32_t n_vertices = 0;
    for (int64_t c = 0; c < n_cells; ++c) {
        int32_t active = cell_vertex[c];
        cell_vertex[c] = active ? n_vertices : -1;
        n_vertices += active;
    }
    ObjectMesh out;
    out.vertices.resize((size_t)n_vertices * 3);
#pragma omp parallel for schedule(static) if (parallel)
    for (int i = 0; i < cx; ++i)
        for (int j = 0; j < cy; ++j)
            for (int k = 0; k < cz; ++k) {
                int32_t v = cell_vertex[((int64_t)i * cy + j) * cz + k];
                if (v >= 0) sn_cell_vertex(g, i, j, k, &out.vertices[3 * (size_t)v]);
            }

    // Quads per sign-changing edge, numbered in sample order.
    std::vector<int32_t> quad_start(n_samples);
#pragma omp parallel for schedule(static) if (parallel)
    for (int i = 0; i < px; ++i)
        for (int j = 0; j < py; ++j)
            for (int k = 0; k < pz; ++k) quad_start[g.at(i, j, k)] = sn_edge_count(g, i, j, k);
    int64_t n_quads = 0;
    for (int64_t s = 0; s < n_samples; ++s) {
        int32_t n = quad_start[s];
        quad_start[s] = (int32_t)n_quads;
        n_quads += n;
    }
    out.faces.resize((size_t)n_quads * 6);
#pragma omp parallel for schedule(static) if (parallel)
    for (int i = 0; i < px; ++i)
        for (int j = 0; j < py; ++j)
            for (int k = 0; k < pz; ++k) {
                int64_t s = g.at(i, j, k);
                int64_t next = s + 1 < n_samples ? quad_start[s + 1] : n_quads;
                if (next > quad_start[s])
                    sn_emit_quads(g, i, j, k, cell_vertex.data(), out.vertices.data(), &out.faces[6 * (size_t)quad_start[s]]);
            }

    // Padded grid units -> object coordinates (padded index 1 is sample 0).
#pragma omp parallel for schedule(static) if (parallel)
    for (int64_t v = 0; v < n_vertices; ++v)
        for (int c = 0; c < 3; ++c) out.vertices[3 * v + c] = origin[c] + (out.vertices[3 * v + c] - 1.0f) * voxel_size;
    return out;
}

}  // namespace

MeshResult surface_nets_cpu(const GridBatch& grids, Progress* progress) {
    std::vector<ObjectMesh> meshes(grids.count);
    const bool per_object = grids.count >= omp_get_max_threads();
    const std::vector<int64_t> order =
        largest_first(grids.count, [&](int64_t b) { return grids.offsets[b + 1] - grids.offsets[b]; });
#pragma omp parallel for schedule(dynamic, 1) if (per_object)
    for (int64_t k = 0; k < grids.count; ++k) {
        const int64_t b = order[k];
        const int32_t* d = grids.dims + 3 * b;
        meshes[b] = mesh_one(grids.values + grids.offsets[b], d[0], d[1], d[2], grids.origin + 3 * b, grids.voxel_size[b],
                             !per_object);
        if (progress) progress->step();
    }
    MeshResult result;
    result.vertex_offsets.assign(grids.count + 1, 0);
    result.face_offsets.assign(grids.count + 1, 0);
    for (int64_t b = 0; b < grids.count; ++b) {
        result.vertex_offsets[b + 1] = result.vertex_offsets[b] + (int64_t)meshes[b].vertices.size() / 3;
        result.face_offsets[b + 1] = result.face_offsets[b] + (int64_t)meshes[b].faces.size() / 3;
    }
    result.vertices.resize(3 * (size_t)result.vertex_offsets[grids.count]);
    result.faces.resize(3 * (size_t)result.face_offsets[grids.count]);
    for (int64_t b = 0; b < grids.count; ++b) {
        std::copy(meshes[b].vertices.begin(), meshes[b].vertices.end(), result.vertices.begin() + 3 * result.vertex_offsets[b]);
        std::copy(meshes[b].faces.begin(), meshes[b].faces.end(), result.faces.begin() + 3 * result.face_offsets[b]);
    }
    return result;
}

}  // namespace meshing
}  // namespace fire3d
