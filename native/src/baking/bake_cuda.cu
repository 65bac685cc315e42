// CUDA texture baking: the same per-element functions as the CPU path (bake.h), one object at a time.
#include <thrust/device_vector.h>
#include <thrust/fill.h>

#include <climits>

#include "baking/bake.h"
#include "cuda_check.h"

namespace fire3d {
namespace baking {
namespace {

template <class T>
const T* raw(const thrust::device_vector<T>& v) { return thrust::raw_pointer_cast(v.data()); }
template <class T>
T* raw(thrust::device_vector<T>& v) { return thrust::raw_pointer_cast(v.data()); }

__global__ void k_raster(const float* uvs, const int32_t* faces, int64_t n_faces, int T, int32_t* owner) {
    int64_t f = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
    if (f >= n_faces) return;
    const int32_t* fv = faces + 3 * f;
    const float* a = uvs + 2 * fv[0];
    const float* b = uvs + 2 * fv[1];
    const float* c = uvs + 2 * fv[2];
    float umin = fminf(a[0], fminf(b[0], c[0])) * T, umax = fmaxf(a[0], fmaxf(b[0], c[0])) * T;
    float vmin = fminf(a[1], fminf(b[1], c[1])) * T, vmax = fmaxf(a[1], fmaxf(b[1], c[1])) * T;
    int x0 = max(0, (int)floorf(umin - 0.5f) - 1), x1 = min(T - 1, (int)ceilf(umax - 0.5f) + 1);
    int y0 = max(0, (int)floorf(vmin - 0.5f) - 1), y1 = min(T - 1, (int)ceilf(vmax - 0.5f) + 1);
    double bary[3];
    for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x)
            if (bk_texel_barycentric(a, b, c, T, x, y, bary)) atomicMin(&owner[(int64_t)y * T + x], (int32_t)f);
}

__global__ void k_texels(const float* verts, const float* norms, const float* uvs, const float* attrs, const int32_t* faces,
                         const float* pose, const int32_t* owner, int T, FrameView view, const int32_t* frame_ids, int n_frames,
                         BakeParams prm, uint8_t* col, uint8_t* mr, uint8_t* source, uint8_t* filled) {
    int64_t t = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
    if (t >= (int64_t)T * T) return;
    source[t] = 0;
    filled[t] = 0;
    int32_t f = owner[t];
    if (f == INT_MAX) return;
    const int32_t* fv = faces + 3 * f;
    double bary[3];
    if (!bk_texel_barycentric(uvs + 2 * fv[0], uvs + 2 * fv[1], uvs + 2 * fv[2], T, (int)(t % T), (int)(t / T), bary)) return;
    float p[3], n[3], attr[5], rgb[3];
    bk_texel_surface(verts, norms, attrs, fv, pose, bary, p, n, attr);
    float w = bk_shade(view, frame_ids, n_frames, prm, p, n, rgb);
    bk_texel_values(w, rgb, attr, col + 3 * t, mr + 3 * t, source + t);
    filled[t] = 1;
}

__global__ void k_dilate(uint8_t* col, uint8_t* mr, const uint8_t* filled, uint8_t* next, int T, int* changed) {
    int64_t t = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
    if (t >= (int64_t)T * T || filled[t]) return;
    if (bk_dilate(col, mr, filled, T, (int)(t % T), (int)(t / T), col + 3 * t, mr + 3 * t)) {
        next[t] = 1;
        *changed = 1;
    }
}

}  // namespace

BakeResult bake_cuda(const MeshBatch& m, const FrameBatch& frames, const BakeParams& prm, Progress* progress) {
    BakeResult result;
    result.texel_offsets.assign(m.count + 1, 0);
    for (int64_t b = 0; b < m.count; ++b)
        result.texel_offsets[b + 1] = result.texel_offsets[b] + (int64_t)m.texture_size[b] * m.texture_size[b];
    const int64_t total = result.texel_offsets[m.count];
    result.base_colour.resize(3 * (size_t)total);
    result.metallic_roughness.resize(3 * (size_t)total);
    result.source.resize((size_t)total);

    std::vector<float> cameras;
    prepare_cameras(frames, cameras);
    // All frames in one device buffer per channel, and per frame a device pointer into it (FrameView's layout).
    const int64_t frame_pix = (int64_t)frames.height * frames.width;
    thrust::device_vector<uint8_t> d_rgb(3 * frame_pix * frames.count);
    thrust::device_vector<float> d_depth(frame_pix * frames.count);
    std::vector<const uint8_t*> rgb_at(frames.count);
    std::vector<const float*> depth_at(frames.count);
    for (int64_t n = 0; n < frames.count; ++n) {
        thrust::copy(frames.rgb[n], frames.rgb[n] + 3 * frame_pix, d_rgb.begin() + 3 * frame_pix * n);
        thrust::copy(frames.depth[n], frames.depth[n] + frame_pix, d_depth.begin() + frame_pix * n);
        rgb_at[n] = raw(d_rgb) + 3 * frame_pix * n;
        depth_at[n] = raw(d_depth) + frame_pix * n;
    }
    thrust::device_vector<const uint8_t*> d_rgb_at(rgb_at.begin(), rgb_at.end());
    thrust::device_vector<const float*> d_depth_at(depth_at.begin(), depth_at.end());
    thrust::device_vector<float> d_cams(cameras.begin(), cameras.end());
    const int64_t V = m.vertex_offsets[m.count], F = m.face_offsets[m.count];
    thrust::device_vector<float> d_verts(m.vertices, m.vertices + 3 * V), d_norms(m.normals, m.normals + 3 * V);
    thrust::device_vector<float> d_uvs(m.uvs, m.uvs + 2 * V), d_attrs(m.attrs, m.attrs + 5 * V);
    thrust::device_vector<int32_t> d_faces(m.faces, m.faces + 3 * F);
    thrust::device_vector<float> d_poses(m.poses, m.poses + 16 * m.count);
    FrameView view{raw(d_rgb_at), raw(d_depth_at), raw(d_cams), frames.height, frames.width};
    thrust::device_vector<int> changed(1);

    for (int64_t b = 0; b < m.count; ++b) {
        const int T = m.texture_size[b];
        const int64_t n_texels = (int64_t)T * T;
        const int64_t v0 = m.vertex_offsets[b], f0 = m.face_offsets[b], n_faces = m.face_offsets[b + 1] - f0;
        std::vector<int32_t> ids = frames_seeing_object(m, b, frames, cameras, prm);
        thrust::device_vector<int32_t> d_ids(ids.begin(), ids.end());
        thrust::device_vector<int32_t> owner(n_texels, INT_MAX);
        thrust::device_vector<uint8_t> col(3 * n_texels), mr(3 * n_texels), source(n_texels), filled(n_texels), next(n_texels);
        if (n_faces > 0) {
            k_raster<<<blocks_for(n_faces), kThreads>>>(raw(d_uvs) + 2 * v0, raw(d_faces) + 3 * f0, n_faces, T, raw(owner));
            F3D_LAUNCH_CHECK();
        }
        k_texels<<<blocks_for(n_texels), kThreads>>>(raw(d_verts) + 3 * v0, raw(d_norms) + 3 * v0, raw(d_uvs) + 2 * v0,
                                                     raw(d_attrs) + 5 * v0, raw(d_faces) + 3 * f0, raw(d_poses) + 16 * b, raw(owner), T,
                                                     view, raw(d_ids), (int)ids.size(), prm, raw(col), raw(mr), raw(source), raw(filled));
        F3D_LAUNCH_CHECK();
        next = filled;
        for (int it = 0; it < prm.padding_iterations; ++it) {
            changed[0] = 0;
            k_dilate<<<blocks_for(n_texels), kThreads>>>(raw(col), raw(mr), raw(filled), raw(next), T, raw(changed));
            F3D_LAUNCH_CHECK();
            if (changed[0] == 0) break;
            filled = next;
        }
        const int64_t o = result.texel_offsets[b];
        std::vector<uint8_t> h_filled(n_texels);
        thrust::copy(col.begin(), col.end(), result.base_colour.begin() + 3 * o);
        thrust::copy(mr.begin(), mr.end(), result.metallic_roughness.begin() + 3 * o);
        thrust::copy(source.begin(), source.end(), result.source.begin() + o);
        thrust::copy(filled.begin(), filled.end(), h_filled.begin());
        fill_remaining(result.base_colour.data() + 3 * o, result.metallic_roughness.data() + 3 * o, h_filled.data(), n_texels);
        if (progress) progress->step();
    }
    return result;
}

}  // namespace baking
}  // namespace fire3d
