// CPU (OpenMP) texture baking: objects one after another, the faces / texels of each in parallel.
#include <omp.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <climits>
#include <cstring>

#include "baking/bake.h"

namespace fire3d {
namespace baking {

void prepare_cameras(const FrameBatch& frames, std::vector<float>& cameras) {
    cameras.assign((size_t)frames.count * kCameraFloats, 0.0f);
    for (int64_t n = 0; n < frames.count; ++n) {
        const float* T = frames.T_world_cam + 16 * n;
        const float* K = frames.K + 9 * n;
        float* cam = cameras.data() + n * kCameraFloats;
        // world-to-camera = [R^T | -R^T t] of the (rigid) camera-to-world pose
        for (int r = 0; r < 3; ++r) {
            double tr = 0;
            for (int c = 0; c < 3; ++c) {
                cam[4 * r + c] = T[4 * c + r];
                tr += (double)T[4 * c + r] * T[4 * c + 3];
            }
            cam[4 * r + 3] = (float)(-tr);
        }
        cam[12] = K[0];
        cam[13] = K[4];
        cam[14] = K[2];
        cam[15] = K[5];
        cam[16] = T[3];
        cam[17] = T[7];
        cam[18] = T[11];
    }
}

namespace {

// Up to `limit` of `candidates` chosen greedily by how well they see the mesh's own surface: each
// pick adds most to the sum, over area-weighted surface samples, of the best cos / z (pixels per
// metre, up to the focal length) any chosen frame gives the sample, counting a frame only where it
// faces the sample and its depth confirms it (so furniture hides the wall behind it). Picks stop
// when the next frame would add under 1 % of that sum: more views cost baking time and sharpen
// nothing. For boxes with a camera inside (the room shell), whose projected size says nothing
// about what a frame sees.
std::vector<int32_t> frames_covering_surface(const MeshBatch& meshes, int64_t b, const FrameBatch& frames,
                                             const std::vector<float>& cameras, const BakeParams& params,
                                             const std::vector<int32_t>& candidates, int limit) {
    const int64_t f0 = meshes.face_offsets[b], f1 = meshes.face_offsets[b + 1];
    const float* verts = meshes.vertices + 3 * meshes.vertex_offsets[b];
    const float* pose = meshes.poses + 16 * b;
    auto world = [&](int32_t v, double out[3]) {
        const float* p = verts + 3 * v;
        for (int r = 0; r < 3; ++r) out[r] = pose[4 * r] * p[0] + pose[4 * r + 1] * p[1] + pose[4 * r + 2] * p[2] + pose[4 * r + 3];
    };
    // Samples about `spacing` apart: on a face k rows of the k(k+1)/2 upward sub-triangles' centroids;
    // faces smaller than a sample's share carry their area on until it adds up to one (their centroid).
    constexpr double kTargetSamples = 10000.0;
    std::vector<double> tri((size_t)(f1 - f0) * 9), cross((size_t)(f1 - f0) * 3), area((size_t)(f1 - f0));
    double total_area = 0;
    for (int64_t f = f0; f < f1; ++f) {
        double* t = tri.data() + 9 * (f - f0);
        for (int k = 0; k < 3; ++k) world(meshes.faces[3 * f + k], t + 3 * k);
        const double e1[3] = {t[3] - t[0], t[4] - t[1], t[5] - t[2]}, e2[3] = {t[6] - t[0], t[7] - t[1], t[8] - t[2]};
        double* cr = cross.data() + 3 * (f - f0);
        cr[0] = e1[1] * e2[2] - e1[2] * e2[1];
        cr[1] = e1[2] * e2[0] - e1[0] * e2[2];
        cr[2] = e1[0] * e2[1] - e1[1] * e2[0];
        area[f - f0] = 0.5 * std::sqrt(cr[0] * cr[0] + cr[1] * cr[1] + cr[2] * cr[2]);
        total_area += area[f - f0];
    }
    if (!(total_area > 0)) return {};
    const double spacing = std::sqrt(total_area / kTargetSamples);
    const double sample_area = spacing * spacing;
    std::vector<std::array<double, 7>> samples;  // position, unit normal, area
    double carried = 0;
    for (int64_t f = f0; f < f1; ++f) {
        const double a = area[f - f0];
        if (!(a > 0)) continue;
        const double* t = tri.data() + 9 * (f - f0);
        const double e1[3] = {t[3] - t[0], t[4] - t[1], t[5] - t[2]}, e2[3] = {t[6] - t[0], t[7] - t[1], t[8] - t[2]};
        const double* cr = cross.data() + 3 * (f - f0);
        const double nrm[3] = {cr[0] / (2.0 * a), cr[1] / (2.0 * a), cr[2] / (2.0 * a)};
        int k = std::min(64, (int)std::lround(std::sqrt(2.0 * a) / spacing));
        double share = k > 0 ? a / (0.5 * k * (k + 1)) : 0.0;
        if (k == 0) {
            carried += a;
            if (carried < sample_area) continue;
            k = 1;
            share = carried;
            carried = 0;
        }
        for (int i = 0; i < k; ++i)
            for (int j = 0; i + j < k; ++j) {
                const double u = (i + 1.0 / 3.0) / k, v = (j + 1.0 / 3.0) / k;
                samples.push_back({t[0] + u * e1[0] + v * e2[0], t[1] + u * e1[1] + v * e2[1], t[2] + u * e1[2] + v * e2[2],
                                   nrm[0], nrm[1], nrm[2], share});
            }
    }
    const int64_t n_samples = (int64_t)samples.size(), n_cand = (int64_t)candidates.size();
    const int H = frames.height, W = frames.width;
    std::vector<float> quality((size_t)(n_samples * n_cand), 0.0f);  // candidate-major
#pragma omp parallel for schedule(static) if (!omp_in_parallel())
    for (int64_t c = 0; c < n_cand; ++c) {
        const int32_t n = candidates[c];
        const float* cam = cameras.data() + (int64_t)n * kCameraFloats;
        const float* depth = frames.depth[n];
        for (int64_t s = 0; s < n_samples; ++s) {
            const double* p = samples[s].data();
            const double z = cam[8] * p[0] + cam[9] * p[1] + cam[10] * p[2] + cam[11];
            if (!(z > 1e-4)) continue;
            const double vx = cam[16] - p[0], vy = cam[17] - p[1], vz = cam[18] - p[2];
            const double cosv = (p[3] * vx + p[4] * vy + p[5] * vz) / std::sqrt(vx * vx + vy * vy + vz * vz);
            if (!(cosv > params.min_cos)) continue;
            const double u = cam[12] * (cam[0] * p[0] + cam[1] * p[1] + cam[2] * p[2] + cam[3]) / z + cam[14];
            const double v = cam[13] * (cam[4] * p[0] + cam[5] * p[1] + cam[6] * p[2] + cam[7]) / z + cam[15];
            if (!(u >= -0.5 && v >= -0.5 && u < W - 0.5 && v < H - 0.5)) continue;
            const int iu = std::min(W - 1, std::max(0, (int)std::floor(u + 0.5)));
            const int iv = std::min(H - 1, std::max(0, (int)std::floor(v + 0.5)));
            const float d = depth[(int64_t)iv * W + iu];
            if (!(d > 0.0f) || std::fabs(z - d) > params.depth_tol_abs + params.depth_tol_rel * z) continue;
            quality[(size_t)(c * n_samples + s)] = (float)(cosv / z);
        }
    }
    std::vector<float> best((size_t)n_samples, 0.0f);
    std::vector<char> taken((size_t)n_cand, 0);
    std::vector<int32_t> out;
    double covered = 0;  // the sum the picks maximise
    while ((int)out.size() < limit) {
        int64_t pick = -1;
        double pick_gain = 0;
        for (int64_t c = 0; c < n_cand; ++c) {
            if (taken[c]) continue;
            double gain = 0;
            for (int64_t s = 0; s < n_samples; ++s) {
                const float q = quality[(size_t)(c * n_samples + s)];
                if (q > best[s]) gain += samples[s][6] * (double)(q - best[s]);
            }
            if (gain > pick_gain) {  // strict: ties keep the earlier frame
                pick_gain = gain;
                pick = c;
            }
        }
        if (pick < 0 || pick_gain < 0.01 * covered) break;  // every sample (nearly) has its best view
        covered += pick_gain;
        taken[pick] = 1;
        out.push_back(candidates[pick]);
        for (int64_t s = 0; s < n_samples; ++s) best[s] = std::max(best[s], quality[(size_t)(pick * n_samples + s)]);
    }
    std::sort(out.begin(), out.end());
    return out;
}

}  // namespace

std::vector<int32_t> frames_seeing_object(const MeshBatch& meshes, int64_t b, const FrameBatch& frames,
                                          const std::vector<float>& cameras, const BakeParams& params) {
    std::vector<int32_t> ids;
    const int64_t v0 = meshes.vertex_offsets[b], v1 = meshes.vertex_offsets[b + 1];
    if (v1 <= v0) return ids;
    float lo[3] = {meshes.vertices[3 * v0], meshes.vertices[3 * v0 + 1], meshes.vertices[3 * v0 + 2]};
    float hi[3] = {lo[0], lo[1], lo[2]};
    for (int64_t v = v0; v < v1; ++v)
        for (int c = 0; c < 3; ++c) {
            lo[c] = std::min(lo[c], meshes.vertices[3 * v + c]);
            hi[c] = std::max(hi[c], meshes.vertices[3 * v + c]);
        }
    const float* pose = meshes.poses + 16 * b;
    double centre[3];
    for (int r = 0; r < 3; ++r) {
        double po[3] = {0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])};
        centre[r] = pose[4 * r] * po[0] + pose[4 * r + 1] * po[1] + pose[4 * r + 2] * po[2] + pose[4 * r + 3];
    }
    std::vector<double> score;
    bool surrounds = false;  // a camera stands within the box: its projected size ranks nothing
    for (int64_t n = 0; n < frames.count; ++n) {
        const float* cam = cameras.data() + n * kCameraFloats;
        double umin = 1e30, umax = -1e30, vmin = 1e30, vmax = -1e30;
        bool behind = false, all_behind = true;
        for (int corner = 0; corner < 8; ++corner) {
            double po[3] = {(corner & 1) ? hi[0] : lo[0], (corner & 2) ? hi[1] : lo[1], (corner & 4) ? hi[2] : lo[2]};
            double pw[3], pc[3];
            for (int r = 0; r < 3; ++r) pw[r] = pose[4 * r] * po[0] + pose[4 * r + 1] * po[1] + pose[4 * r + 2] * po[2] + pose[4 * r + 3];
            for (int r = 0; r < 3; ++r) pc[r] = cam[4 * r] * pw[0] + cam[4 * r + 1] * pw[1] + cam[4 * r + 2] * pw[2] + cam[4 * r + 3];
            if (pc[2] <= 1e-3) {
                behind = true;
                continue;
            }
            all_behind = false;
            double u = cam[12] * pc[0] / pc[2] + cam[14], v = cam[13] * pc[1] / pc[2] + cam[15];
            umin = std::min(umin, u); umax = std::max(umax, u);
            vmin = std::min(vmin, v); vmax = std::max(vmax, v);
        }
        if (all_behind) continue;
        bool overlaps = umax >= -1 && umin <= frames.width && vmax >= -1 && vmin <= frames.height;
        if (!(behind || overlaps)) continue;
        ids.push_back((int32_t)n);
        if (behind && !surrounds) {  // is the camera within the box (object frame, pose rigid)?
            double d[3] = {cam[16] - pose[3], cam[17] - pose[7], cam[18] - pose[11]}, po[3];
            for (int c = 0; c < 3; ++c) po[c] = pose[c] * d[0] + pose[4 + c] * d[1] + pose[8 + c] * d[2];
            surrounds = po[0] >= lo[0] && po[0] <= hi[0] && po[1] >= lo[1] && po[1] <= hi[1] && po[2] >= lo[2] && po[2] <= hi[2];
        }
        // Pixels of the box inside the image: how finely this frame sees the object.
        double w = std::min(umax, (double)frames.width) - std::max(umin, 0.0);
        double h = std::min(vmax, (double)frames.height) - std::max(vmin, 0.0);
        score.push_back(behind ? 0.0 : std::max(w, 0.0) * std::max(h, 0.0));
    }
    const int limit = params.max_views;
    if (limit <= 0 || (int)ids.size() <= limit) return ids;
    if (surrounds) {
        std::vector<int32_t> covering = frames_covering_surface(meshes, b, frames, cameras, params, ids, limit);
        if (!covering.empty()) return covering;  // else (no sample confirmed by any depth) rank the box as below
    }

    std::vector<int> order(ids.size());
    for (size_t i = 0; i < order.size(); ++i) order[i] = (int)i;
    std::stable_sort(order.begin(), order.end(), [&](int a, int c) { return score[a] > score[c]; });
    std::vector<std::array<double, 3>> dirs(ids.size());
    for (size_t i = 0; i < ids.size(); ++i) {
        const float* cam = cameras.data() + (int64_t)ids[i] * kCameraFloats;
        double d[3] = {centre[0] - cam[16], centre[1] - cam[17], centre[2] - cam[18]};
        double len = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        for (int c = 0; c < 3; ++c) dirs[i][c] = len > 0 ? d[c] / len : 0.0;
    }
    const double cos_min = std::cos((double)params.min_view_angle);
    std::vector<char> taken(ids.size(), 0);
    std::vector<int> chosen;
    for (int pass = 0; pass < 2 && (int)chosen.size() < limit; ++pass)
        for (int i : order) {
            if ((int)chosen.size() >= limit) break;
            if (taken[i]) continue;
            bool distinct = true;
            for (int j : chosen)
                if (dirs[i][0] * dirs[j][0] + dirs[i][1] * dirs[j][1] + dirs[i][2] * dirs[j][2] > cos_min) distinct = false;
            if (pass == 1 || distinct) {
                taken[i] = 1;
                chosen.push_back(i);
            }
        }
    std::vector<int32_t> out;
    for (int i : chosen) out.push_back(ids[i]);
    std::sort(out.begin(), out.end());  // frame order: the colour sums do not depend on the choice order
    return out;
}

void fill_remaining(uint8_t* col, uint8_t* mr, const uint8_t* filled, int64_t n_texels) {
    uint64_t sc[3] = {0, 0, 0}, sm[3] = {0, 0, 0}, count = 0;
    for (int64_t t = 0; t < n_texels; ++t) {
        if (!filled[t]) continue;
        for (int c = 0; c < 3; ++c) {
            sc[c] += col[3 * t + c];
            sm[c] += mr[3 * t + c];
        }
        ++count;
    }
    uint8_t mean_col[3] = {128, 128, 128}, mean_mr[3] = {255, 128, 0};
    if (count > 0)
        for (int c = 0; c < 3; ++c) {
            mean_col[c] = (uint8_t)((sc[c] + count / 2) / count);
            mean_mr[c] = (uint8_t)((sm[c] + count / 2) / count);
        }
    for (int64_t t = 0; t < n_texels; ++t) {
        if (filled[t]) continue;
        for (int c = 0; c < 3; ++c) {
            col[3 * t + c] = mean_col[c];
            mr[3 * t + c] = mean_mr[c];
        }
    }
}

namespace {

// Empty 8-neighbours of texel t not queued yet, appended to out (and marked queued).
void push_empty_neighbours(const uint8_t* filled, uint8_t* queued, int T, int64_t t, std::vector<int64_t>& out) {
    const int x = (int)(t % T), y = (int)(t / T);
    for (int dy = -1; dy <= 1; ++dy) {
        const int yy = y + dy;
        if (yy < 0 || yy >= T) continue;
        for (int dx = -1; dx <= 1; ++dx) {
            const int xx = x + dx;
            if (xx < 0 || xx >= T) continue;
            const int64_t q = (int64_t)yy * T + xx;
            if (filled[q] || queued[q]) continue;
            queued[q] = 1;
            out.push_back(q);
        }
    }
}

// Empty texels with at least one filled 8-neighbour, in texel order. Whether a 3x3 block holds a
// filled texel is an OR across each row's neighbours, then across three rows: byte loops that
// vectorise, where testing each empty texel's neighbours one by one branched on every one.
std::vector<int64_t> dilation_frontier(const uint8_t* filled, int T) {
    std::vector<uint8_t> across((size_t)T * T);  // filled[x - 1] | filled[x] | filled[x + 1] of each row
    for (int y = 0; y < T; ++y) {
        const uint8_t* f = filled + (int64_t)y * T;
        uint8_t* r = across.data() + (int64_t)y * T;
        for (int x = 0; x < T; ++x) r[x] = f[x] | (x > 0 ? f[x - 1] : 0) | (x + 1 < T ? f[x + 1] : 0);
    }
    std::vector<int64_t> out;
    std::vector<uint8_t> near((size_t)T);
    for (int y = 0; y < T; ++y) {
        const uint8_t* f = filled + (int64_t)y * T;
        const uint8_t* mid = across.data() + (int64_t)y * T;
        const uint8_t* up = y > 0 ? mid - T : mid;
        const uint8_t* down = y + 1 < T ? mid + T : mid;
        for (int x = 0; x < T; ++x) near[x] = (uint8_t)((up[x] | mid[x] | down[x]) & (f[x] ^ 1));
        for (int x = 0; x < T; ++x)
            if (near[x]) out.push_back((int64_t)y * T + x);
    }
    return out;
}

// Whether every point of the world box [lo, hi] is behind frame fi's camera or projects outside its
// image (bk_view_geometry rejects them all), judged from the box corners with a pixel of slack
// (projection keeps a convex set in front of the camera convex).
bool tile_outside_view(const FrameView& view, int fi, const float lo[3], const float hi[3]) {
    const float* cam = view.cameras + (int64_t)fi * kCameraFloats;
    double zmin = INFINITY, zmax = -INFINITY, umin = INFINITY, umax = -INFINITY, vmin = INFINITY, vmax = -INFINITY;
    for (int corner = 0; corner < 8; ++corner) {
        const double p[3] = {(corner & 1) ? hi[0] : lo[0], (corner & 2) ? hi[1] : lo[1], (corner & 4) ? hi[2] : lo[2]};
        double q[3];
        for (int r = 0; r < 3; ++r) q[r] = cam[4 * r] * p[0] + cam[4 * r + 1] * p[1] + cam[4 * r + 2] * p[2] + cam[4 * r + 3];
        zmin = std::min(zmin, q[2]);
        zmax = std::max(zmax, q[2]);
        const double u = cam[12] * q[0] / q[2] + cam[14], v = cam[13] * q[1] / q[2] + cam[15];
        umin = std::min(umin, u);
        umax = std::max(umax, u);
        vmin = std::min(vmin, v);
        vmax = std::max(vmax, v);
    }
    if (zmax < 0.0) return true;   // wholly behind the camera (z <= 1e-4 is rejected)
    if (zmin < 1e-3) return false;  // straddles the camera plane: no pixel bound from the corners
    return umax < -1.5 || umin > view.width + 0.5 || vmax < -1.5 || vmin > view.height + 0.5;
}

inline void atomic_min(int32_t* addr, int32_t value) {
    int32_t cur = __atomic_load_n(addr, __ATOMIC_RELAXED);
    while (value < cur && !__atomic_compare_exchange_n(addr, &cur, value, true, __ATOMIC_RELAXED, __ATOMIC_RELAXED)) {
    }
}

// parallel: the texels of this object in parallel (else the caller runs one object per thread).
void bake_one(const MeshBatch& m, int64_t b, const FrameView& view, const std::vector<int32_t>& frame_ids,
              const BakeParams& prm, uint8_t* col, uint8_t* mr, uint8_t* source, bool parallel) {
    const int T = m.texture_size[b];
    const int64_t n_texels = (int64_t)T * T;
    const int64_t f0 = m.face_offsets[b], n_faces = m.face_offsets[b + 1] - f0;
    const int64_t v0 = m.vertex_offsets[b];
    const float* verts = m.vertices + 3 * v0;
    const float* norms = m.normals + 3 * v0;
    const float* uvs = m.uvs + 2 * v0;
    const float* attrs = m.attrs + 5 * v0;
    const int32_t* faces = m.faces + 3 * f0;
    const float* pose = m.poses + 16 * b;

    // 1. Rasterise: each texel is owned by the lowest-index face containing its centre.
    std::vector<int32_t> owner(n_texels, INT32_MAX);
#pragma omp parallel for schedule(dynamic, 256) if (parallel)
    for (int64_t f = 0; f < n_faces; ++f) {
        const int32_t* fv = faces + 3 * f;
        const float* a = uvs + 2 * fv[0];
        const float* bb = uvs + 2 * fv[1];
        const float* c = uvs + 2 * fv[2];
        float umin = std::min({a[0], bb[0], c[0]}) * T, umax = std::max({a[0], bb[0], c[0]}) * T;
        float vmin = std::min({a[1], bb[1], c[1]}) * T, vmax = std::max({a[1], bb[1], c[1]}) * T;
        int x0 = std::max(0, (int)std::floor(umin - 0.5f) - 1), x1 = std::min(T - 1, (int)std::ceil(umax - 0.5f) + 1);
        int y0 = std::max(0, (int)std::floor(vmin - 0.5f) - 1), y1 = std::min(T - 1, (int)std::ceil(vmax - 0.5f) + 1);
        double bary[3];
        for (int y = y0; y <= y1; ++y)
            for (int x = x0; x <= x1; ++x)
                if (bk_texel_barycentric(a, bb, c, T, x, y, bary)) atomic_min(&owner[(int64_t)y * T + x], (int32_t)f);
    }

    // 2. Covered texels: surface point, observed or fallback colour, material. Tiles of texels run
    // frame by frame so each frame's image stays in cache; each texel's sums keep the frame order.
    std::vector<uint8_t> filled(n_texels, 0);
    const int n_frames = (int)frame_ids.size();
    // Square tiles: compact on the surface, so compact in each image.
    constexpr int kSide = 32, kTile = kSide * kSide;
    const int tiles_x = (T + kSide - 1) / kSide;
    const int64_t n_tiles = (int64_t)tiles_x * tiles_x;
#pragma omp parallel for schedule(dynamic, 1) if (parallel)
    for (int64_t tile = 0; tile < n_tiles; ++tile) {
        const int tx0 = (int)(tile % tiles_x) * kSide, ty0 = (int)(tile / tiles_x) * kSide;
        // Structure of arrays: the geometric view test runs over the tile in SIMD lanes.
        float px[kTile], py[kTile], pz[kTile], nx[kTile], ny[kTile], nz[kTile], attr[kTile][5], acc[kTile][3], wsum[kTile];
        float u[kTile], v[kTile], z[kTile], cosv[kTile];
        int nearest[kTile];
        uint8_t in_view[kTile];
        int64_t covered[kTile];
        int n_covered = 0;
        for (int i = 0; i < kTile; ++i) {
            const int x = tx0 + i % kSide, y = ty0 + i / kSide;
            if (x >= T || y >= T) continue;
            const int64_t t = (int64_t)y * T + x;
            source[t] = 0;
            int32_t f = owner[t];
            if (f == INT32_MAX) continue;
            const int32_t* fv = faces + 3 * f;
            double bary[3];
            if (!bk_texel_barycentric(uvs + 2 * fv[0], uvs + 2 * fv[1], uvs + 2 * fv[2], T, x, y, bary)) continue;
            const int c = n_covered++;
            covered[c] = t;
            float p[3], n[3];
            bk_texel_surface(verts, norms, attrs, fv, pose, bary, p, n, attr[c]);
            px[c] = p[0], py[c] = p[1], pz[c] = p[2];
            nx[c] = n[0], ny[c] = n[1], nz[c] = n[2];
            acc[c][0] = acc[c][1] = acc[c][2] = 0.0f;
            wsum[c] = 0.0f;
        }
        if (n_covered == 0) continue;
        float lo[3] = {px[0], py[0], pz[0]}, hi[3] = {lo[0], lo[1], lo[2]};
        for (int c = 1; c < n_covered; ++c) {
            lo[0] = std::min(lo[0], px[c]), hi[0] = std::max(hi[0], px[c]);
            lo[1] = std::min(lo[1], py[c]), hi[1] = std::max(hi[1], py[c]);
            lo[2] = std::min(lo[2], pz[c]), hi[2] = std::max(hi[2], pz[c]);
        }
        for (int k = 0; k < n_frames; ++k) {
            const int fi = frame_ids[k];
            if (tile_outside_view(view, fi, lo, hi)) continue;  // no texel of the tile can land in it
            const float* cam = view.cameras + (int64_t)fi * kCameraFloats;
            for (int c = 0; c < n_covered; ++c)
                in_view[c] = bk_view_geometry(cam, view.width, view.height, prm, px[c], py[c], pz[c], nx[c], ny[c], nz[c], &u[c],
                                              &v[c], &nearest[c], &z[c], &cosv[c]);
            for (int c = 0; c < n_covered; ++c)
                if (in_view[c]) bk_view_sample(view, fi, prm, u[c], v[c], nearest[c], z[c], cosv[c], acc[c], &wsum[c]);
        }
        for (int c = 0; c < n_covered; ++c) {
            const int64_t t = covered[c];
            float rgb[3];
            bk_finish_shade(acc[c], wsum[c], rgb);
            bk_texel_values(wsum[c], rgb, attr[c], col + 3 * t, mr + 3 * t, source + t);
            filled[t] = 1;
        }
    }

    // 3. Pad across UV seams: dilate into empty texels, then fill what is left with the mean. Only
    // the frontier (empty texels next to ones filled in the previous round) can change in a round,
    // so each round visits those instead of the whole atlas; the result is that of a full sweep.
    std::vector<int64_t> frontier = dilation_frontier(filled.data(), T);
    std::vector<uint8_t> queued(n_texels, 0);
    std::vector<uint8_t> grew;
    for (int it = 0; it < prm.padding_iterations && !frontier.empty(); ++it) {
        const int64_t n_front = (int64_t)frontier.size();
        grew.assign((size_t)n_front, 0);
#pragma omp parallel for schedule(static) if (parallel)
        for (int64_t i = 0; i < n_front; ++i) {
            const int64_t t = frontier[i];
            grew[i] = bk_dilate(col, mr, filled.data(), T, (int)(t % T), (int)(t / T), col + 3 * t, mr + 3 * t);
        }
        std::vector<int64_t> next;
        for (int64_t i = 0; i < n_front; ++i)
            if (grew[i]) filled[frontier[i]] = 1;
        for (int64_t i = 0; i < n_front; ++i)
            if (grew[i]) push_empty_neighbours(filled.data(), queued.data(), T, frontier[i], next);
        frontier.swap(next);
    }
    fill_remaining(col, mr, filled.data(), n_texels);
}

}  // namespace

BakeResult bake_cpu(const MeshBatch& meshes, const FrameBatch& frames, const BakeParams& params, Progress* progress) {
    BakeResult result;
    result.texel_offsets.assign(meshes.count + 1, 0);
    for (int64_t b = 0; b < meshes.count; ++b)
        result.texel_offsets[b + 1] = result.texel_offsets[b] + (int64_t)meshes.texture_size[b] * meshes.texture_size[b];
    const int64_t total = result.texel_offsets[meshes.count];
    result.base_colour.resize(3 * (size_t)total);
    result.metallic_roughness.resize(3 * (size_t)total);
    result.source.resize((size_t)total);
    std::vector<float> cameras;
    prepare_cameras(frames, cameras);
    FrameView view{frames.rgb, frames.depth, cameras.data(), frames.height, frames.width};
    // Largest atlases first. An atlas holding more than a thread's fair share of all the texels (the
    // room shell of a room with few objects) is baked by every thread, its texels in parallel; the
    // rest one object per thread (no barriers between the short steps of each object). An object's
    // texels do not depend on which thread bakes it, so every schedule gives the same atlases.
    const std::vector<int64_t> order = largest_first(meshes.count, [&](int64_t b) { return meshes.texture_size[b]; });
    const int threads = omp_get_max_threads();
    int64_t shared = 0;  // order[0, shared): baked by all threads together
    while (shared < meshes.count) {
        const int64_t texels = result.texel_offsets[order[shared] + 1] - result.texel_offsets[order[shared]];
        if (meshes.count - shared >= threads && texels * threads <= total) break;
        ++shared;
    }
    auto bake = [&](int64_t b, bool parallel) {
        std::vector<int32_t> ids = frames_seeing_object(meshes, b, frames, cameras, params);
        const int64_t o = result.texel_offsets[b];
        bake_one(meshes, b, view, ids, params, result.base_colour.data() + 3 * o, result.metallic_roughness.data() + 3 * o,
                 result.source.data() + o, parallel);
        if (progress) progress->step();
    };
    for (int64_t i = 0; i < shared; ++i) bake(order[i], true);
#pragma omp parallel for schedule(dynamic, 1)
    for (int64_t i = shared; i < meshes.count; ++i) bake(order[i], false);
    return result;
}

}  // namespace baking
}  // namespace fire3d
