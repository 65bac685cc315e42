// CUDA surface nets: the same per-element functions as the CPU path (surface_nets.h), one object at a time.
#include <thrust/device_vector.h>
#include <thrust/execution_policy.h>
#include <thrust/scan.h>

#include "cuda_check.h"
#include "meshing/surface_nets.h"

namespace fire3d {

int cuda_device_count() {
    int n = 0;
    if (cudaGetDeviceCount(&n) != cudaSuccess) {
        cudaGetLastError();  // clear the sticky "no driver / no device" error
        return 0;
    }
    return n;
}

namespace meshing {
namespace {

__device__ inline void unflatten(int64_t idx, int ny, int nz, int& i, int& j, int& k) {
    k = (int)(idx % nz);
    j = (int)((idx / nz) % ny);
    i = (int)(idx / ((int64_t)ny * nz));
}

__global__ void k_pad(const float* src, int X, int Y, int Z, float outside, Padded g, int64_t n) {
    int64_t idx = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
    if (idx >= n) return;
    int i, j, k;
    unflatten(idx, g.py, g.pz, i, j, k);
    g.w[idx] = sn_padded_value(src, X, Y, Z, i, j, k, outside);
}

__global__ void k_fill(Padded g, float* out, float fill, int* changed, int64_t n) {
    int64_t idx = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
    if (idx >= n) return;
    int i, j, k;
    unflatten(idx, g.py, g.pz, i, j, k);
    bool fix = sn_needs_fill(g, i, j, k);
    out[idx] = fix ? fill : g.w[idx];
    if (fix) *changed = 1;
}

__global__ void k_cell_active(Padded g, int32_t* flags, int64_t n) {
    int64_t idx = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
    if (idx >= n) return;
    int i, j, k;
    unflatten(idx, g.py - 1, g.pz - 1, i, j, k);
    int m = sn_cell_mask(g, i, j, k);
    flags[idx] = (m != 0 && m != 255) ? 1 : 0;
}

__global__ void k_cell_vertex(Padded g, const int32_t* flags, int32_t* ids, float* verts, int64_t n) {
    int64_t idx = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
    if (idx >= n) return;
    if (!flags[idx]) {
        ids[idx] = -1;
        return;
    }
    int i, j, k;
    unflatten(idx, g.py - 1, g.pz - 1, i, j, k);
    sn_cell_vertex(g, i, j, k, verts + 3 * (int64_t)ids[idx]);
}

__global__ void k_edge_count(Padded g, int32_t* counts, int64_t n) {
    int64_t idx = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
    if (idx >= n) return;
    int i, j, k;
    unflatten(idx, g.py, g.pz, i, j, k);
    counts[idx] = sn_edge_count(g, i, j, k);
}

__global__ void k_emit(Padded g, const int32_t* counts, const int32_t* starts, const int32_t* ids, const float* verts,
                       int32_t* tris, int64_t n) {
    int64_t idx = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
    if (idx >= n || counts[idx] == 0) return;
    int i, j, k;
    unflatten(idx, g.py, g.pz, i, j, k);
    sn_emit_quads(g, i, j, k, ids, verts, tris + 6 * (int64_t)starts[idx]);
}

__global__ void k_to_object(float* verts, int64_t n, float ox, float oy, float oz, float vs) {
    int64_t idx = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
    if (idx >= n) return;
    const float o[3] = {ox, oy, oz};
    for (int c = 0; c < 3; ++c) verts[3 * idx + c] = o[c] + (verts[3 * idx + c] - 1.0f) * vs;
}

int32_t scan_total(const thrust::device_vector<int32_t>& in, thrust::device_vector<int32_t>& out) {
    thrust::exclusive_scan(thrust::device, in.begin(), in.end(), out.begin());
    int32_t last_in = in.back(), last_out = out.back();
    return last_in + last_out;
}

}  // namespace

MeshResult surface_nets_cuda(const GridBatch& grids, Progress* progress) {
    MeshResult result;
    result.vertex_offsets.assign(grids.count + 1, 0);
    result.face_offsets.assign(grids.count + 1, 0);
    std::vector<std::vector<float>> all_verts(grids.count);
    std::vector<std::vector<int32_t>> all_faces(grids.count);
    for (int64_t b = 0; b < grids.count; ++b) {
        const int X = grids.dims[3 * b], Y = grids.dims[3 * b + 1], Z = grids.dims[3 * b + 2];
        const float vs = grids.voxel_size[b];
        const float outside = vs > 0 ? vs : 1.0f;
        const int px = X + 2, py = Y + 2, pz = Z + 2;
        const int64_t n_samples = (int64_t)px * py * pz;
        const int64_t n_src = (int64_t)X * Y * Z;
        thrust::device_vector<float> src(grids.values + grids.offsets[b], grids.values + grids.offsets[b] + n_src);
        thrust::device_vector<float> a(n_samples), w2(n_samples);
        thrust::device_vector<int> changed(1);
        Padded g{thrust::raw_pointer_cast(a.data()), px, py, pz};
        k_pad<<<blocks_for(n_samples), kThreads>>>(thrust::raw_pointer_cast(src.data()), X, Y, Z, outside, g, n_samples);
        F3D_LAUNCH_CHECK();
        for (;;) {
            changed[0] = 0;
            g.w = thrust::raw_pointer_cast(a.data());
            k_fill<<<blocks_for(n_samples), kThreads>>>(g, thrust::raw_pointer_cast(w2.data()), -1e-3f * outside,
                                                        thrust::raw_pointer_cast(changed.data()), n_samples);
            F3D_LAUNCH_CHECK();
            a.swap(w2);
            if (changed[0] == 0) break;
        }
        g.w = thrust::raw_pointer_cast(a.data());

        const int64_t n_cells = (int64_t)(px - 1) * (py - 1) * (pz - 1);
        thrust::device_vector<int32_t> flags(n_cells), ids(n_cells);
        k_cell_active<<<blocks_for(n_cells), kThreads>>>(g, thrust::raw_pointer_cast(flags.data()), n_cells);
        F3D_LAUNCH_CHECK();
        const int32_t n_vertices = scan_total(flags, ids);
        thrust::device_vector<float> verts(3 * (size_t)n_vertices + 3);
        k_cell_vertex<<<blocks_for(n_cells), kThreads>>>(g, thrust::raw_pointer_cast(flags.data()), thrust::raw_pointer_cast(ids.data()),
                                                         thrust::raw_pointer_cast(verts.data()), n_cells);
        F3D_LAUNCH_CHECK();

        thrust::device_vector<int32_t> counts(n_samples), starts(n_samples);
        k_edge_count<<<blocks_for(n_samples), kThreads>>>(g, thrust::raw_pointer_cast(counts.data()), n_samples);
        F3D_LAUNCH_CHECK();
        const int32_t n_quads = scan_total(counts, starts);
        thrust::device_vector<int32_t> tris(6 * (size_t)n_quads + 6);
        k_emit<<<blocks_for(n_samples), kThreads>>>(g, thrust::raw_pointer_cast(counts.data()), thrust::raw_pointer_cast(starts.data()),
                                                    thrust::raw_pointer_cast(ids.data()), thrust::raw_pointer_cast(verts.data()),
                                                    thrust::raw_pointer_cast(tris.data()), n_samples);
        F3D_LAUNCH_CHECK();
        const float* o = grids.origin + 3 * b;
        if (n_vertices > 0) {
            k_to_object<<<blocks_for(n_vertices), kThreads>>>(thrust::raw_pointer_cast(verts.data()), n_vertices, o[0], o[1], o[2], vs);
            F3D_LAUNCH_CHECK();
        }
        all_verts[b].resize(3 * (size_t)n_vertices);
        all_faces[b].resize(6 * (size_t)n_quads);
        thrust::copy(verts.begin(), verts.begin() + 3 * (size_t)n_vertices, all_verts[b].begin());
        thrust::copy(tris.begin(), tris.begin() + 6 * (size_t)n_quads, all_faces[b].begin());
        result.vertex_offsets[b + 1] = result.vertex_offsets[b] + n_vertices;
        result.face_offsets[b + 1] = result.face_offsets[b] + 2 * (int64_t)n_quads;
        if (progress) progress->step();
    }
    for (int64_t b = 0; b < grids.count; ++b) {
        result.vertices.insert(result.vertices.end(), all_verts[b].begin(), all_verts[b].end());
        result.faces.insert(result.faces.end(), all_faces[b].begin(), all_faces[b].end());
    }
    return result;
}

}  // namespace meshing
}  // namespace fire3d
