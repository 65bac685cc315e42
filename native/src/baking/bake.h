// Texture baking from posed RGB-D frames, batched over objects.
//
// Per object b: a mesh (vertices, per-vertex outward normals, per-vertex UVs in the glTF convention:
// (0, 0) is the top-left corner of the atlas, texel column = u * T, row = v * T, texel centres at
// half-integers), per-vertex attributes (sRGB colour in [0, 1], roughness, metallic), the
// object-to-world pose and its atlas size T. Per scene: the frames (sRGB uint8 RGB, metric z-depth,
// K, camera-to-world pose, OpenCV axes), each image where the caller keeps it (no packed copy).
//
// Every texel whose centre lies in a UV triangle (edges inclusive; the lowest face index wins a
// shared edge) is placed on the surface and projected into every frame that may see the object.
// A frame sees it when the point is in front, inside the image, faces the camera
// (cos > min_cos) and passes the depth test |z - depth| < tol_abs + tol_rel * z at the nearest pixel.
// Colours (bilinear) are averaged in sRGB with weight cos^angle_power / z^2; texels no frame saw
// take the interpolated vertex colour. Filled texels are then dilated into empty ones for
// padding_iterations rounds (integer averages of the 8 neighbours) and any texel still empty takes
// the mean of the filled ones, so every texel is filled. Outputs: base colour (T, T, 3) sRGB,
// metallicRoughness (T, T, 3) glTF layout (R = 255, G = roughness, B = metallic), and a source map
// (0 = padding, 1 = fallback attribute, 2 = observed).
//
// The per-element functions are shared by bake_cpu.cpp and bake_cuda.cu.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "common.h"

namespace fire3d {
namespace baking {

struct MeshBatch {
    const float* vertices;  // (sum V, 3) object coordinates
    const float* normals;   // (sum V, 3) object coordinates, outward
    const float* uvs;       // (sum V, 2)
    const float* attrs;     // (sum V, 5): r, g, b in [0, 1] sRGB, roughness, metallic
    const int32_t* faces;   // (sum F, 3), indices local to each object
    const int64_t* vertex_offsets;  // (B + 1)
    const int64_t* face_offsets;    // (B + 1)
    const float* poses;     // (B, 4, 4) object to world
    const int32_t* texture_size;  // (B)
    int64_t count;
};

struct FrameBatch {
    const uint8_t* const* rgb;  // N pointers to (H, W, 3)
    const float* const* depth;  // N pointers to (H, W)
    const float* K;        // (N, 3, 3)
    const float* T_world_cam;  // (N, 4, 4)
    int64_t count;
    int height, width;
};

struct BakeParams {
    float depth_tol_abs = 0.02f;
    float depth_tol_rel = 0.01f;
    float angle_power = 2.0f;
    float min_cos = 0.05f;
    int padding_iterations = 16;
    int max_views = 16;           // per object, the best frames by projected size and spread of directions (0 = all)
    float min_view_angle = 0.2f;  // radians between chosen viewing directions before closer duplicates are taken
};

struct BakeResult {
    std::vector<uint8_t> base_colour;         // packed (sum T^2, 3)
    std::vector<uint8_t> metallic_roughness;  // packed (sum T^2, 3)
    std::vector<uint8_t> source;              // packed (sum T^2)
    std::vector<int64_t> texel_offsets;       // (B + 1)
};

BakeResult bake_cpu(const MeshBatch& meshes, const FrameBatch& frames, const BakeParams& params, Progress* progress);
#if defined(FIRE3D_WITH_CUDA)
BakeResult bake_cuda(const MeshBatch& meshes, const FrameBatch& frames, const BakeParams& params, Progress* progress);
#endif

// Per frame: world-to-camera rows (12), fx, fy, cx, cy, camera centre (3).
constexpr int kCameraFloats = 19;
void prepare_cameras(const FrameBatch& frames, std::vector<float>& cameras);
// Frames whose image may contain the object (conservative box test), in frame order. With
// params.max_views > 0, at most that many: greedily the frames where the object's box covers most
// pixels, skipping ones whose viewing direction is within min_view_angle of a chosen one until
// no other frames are left, so the object is seen from all sides at the best resolution. When a
// camera stands within the box (the room shell), its projected size ranks nothing: then the frames
// that together see the mesh's own surface samples best (facing them, depth-confirmed), greedily.
std::vector<int32_t> frames_seeing_object(const MeshBatch& meshes, int64_t b, const FrameBatch& frames,
                                          const std::vector<float>& cameras, const BakeParams& params);

// Texels still empty after dilation take the (integer) mean of the filled ones.
void fill_remaining(uint8_t* col, uint8_t* mr, const uint8_t* filled, int64_t n_texels);

// ---- per-element logic shared by CPU and CUDA -------------------------------------------------

struct FrameView {
    const uint8_t* const* rgb;  // per frame (H, W, 3)
    const float* const* depth;  // per frame (H, W)
    const float* cameras;       // (N, kCameraFloats)
    int height, width;
};

// Barycentrics of the texel centre (x + 0.5, y + 0.5) in the UV triangle (pixel units); false if outside.
F3D_HD bool bk_texel_barycentric(const float* uv0, const float* uv1, const float* uv2, int T, int x, int y, double bary[3]) {
    double ax = (double)uv0[0] * T, ay = (double)uv0[1] * T;
    double bx = (double)uv1[0] * T, by = (double)uv1[1] * T;
    double cx = (double)uv2[0] * T, cy = (double)uv2[1] * T;
    double px = x + 0.5, py = y + 0.5;
    double area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax);
    if (fabs(area) < 1e-12) return false;
    double w0 = ((bx - px) * (cy - py) - (by - py) * (cx - px)) / area;
    double w1 = ((cx - px) * (ay - py) - (cy - py) * (ax - px)) / area;
    double w2 = 1.0 - w0 - w1;
    const double eps = -1e-9;
    if (w0 < eps || w1 < eps || w2 < eps) return false;
    bary[0] = w0; bary[1] = w1; bary[2] = w2;
    return true;
}

F3D_HD uint8_t bk_quantize(float x) {
    float v = x * 255.0f + 0.5f;
    v = v < 0.0f ? 0.0f : (v > 255.0f ? 255.0f : v);
    return (uint8_t)v;
}

// Surface point and normal of a texel in world coordinates and its attributes, from the barycentrics.
F3D_HD void bk_texel_surface(const float* vertices, const float* normals, const float* attrs, const int32_t* face,
                             const float* pose, const double bary[3], float p_world[3], float n_world[3], float attr[5]) {
    float p[3] = {0, 0, 0}, n[3] = {0, 0, 0};
    for (int c = 0; c < 5; ++c) attr[c] = 0;
    for (int k = 0; k < 3; ++k) {
        float w = (float)bary[k];
        int v = face[k];
        for (int c = 0; c < 3; ++c) {
            p[c] += w * vertices[3 * v + c];
            n[c] += w * normals[3 * v + c];
        }
        for (int c = 0; c < 5; ++c) attr[c] += w * attrs[5 * v + c];
    }
    float len2 = 0;
    for (int r = 0; r < 3; ++r) {
        p_world[r] = pose[4 * r] * p[0] + pose[4 * r + 1] * p[1] + pose[4 * r + 2] * p[2] + pose[4 * r + 3];
        n_world[r] = pose[4 * r] * n[0] + pose[4 * r + 1] * n[1] + pose[4 * r + 2] * n[2];
        len2 += n_world[r] * n_world[r];
    }
    float inv = len2 > 0 ? 1.0f / sqrtf(len2) : 0.0f;
    for (int r = 0; r < 3; ++r) n_world[r] *= inv;
}

// cos^power; small integer powers by multiplication (exact, and much cheaper than powf).
F3D_HD float bk_pow(float x, float power) {
    if (power == 1.0f) return x;
    if (power == 2.0f) return x * x;
    if (power == 3.0f) return x * x * x;
    if (power == 4.0f) return (x * x) * (x * x);
    return powf(x, power);
}

F3D_HD void bk_finish_shade(const float acc[3], float wsum, float rgb[3]) {
    if (wsum > 0)
        for (int c = 0; c < 3; ++c) rgb[c] = acc[c] / wsum;
}

F3D_HD float bk_pixel(const uint8_t* img, int W, int x, int y, int c) { return (float)img[((int64_t)y * W + x) * 3 + c]; }

// Whether frame fi's camera sees surface point (px, py, pz) with normal (nx, ny, nz) by geometry
// alone: in front, facing it (cos > min_cos) and inside the image; then the projected pixel (u, v),
// the index of its nearest pixel in the image, the depth z and the cosine. Branch-free, so the CPU
// path runs it over a tile of points in SIMD lanes (the outputs of a point it rejects are unused).
F3D_HD bool bk_view_geometry(const float* cam, int W, int H, const BakeParams& prm, float px, float py, float pz, float nx,
                             float ny, float nz, float* u, float* v, int* nearest, float* z, float* cosv) {
    const float x = cam[0] * px + cam[1] * py + cam[2] * pz + cam[3];
    const float y = cam[4] * px + cam[5] * py + cam[6] * pz + cam[7];
    *z = cam[8] * px + cam[9] * py + cam[10] * pz + cam[11];
    const float vx = cam[16] - px, vy = cam[17] - py, vz = cam[18] - pz;
    *cosv = (nx * vx + ny * vy + nz * vz) / sqrtf(vx * vx + vy * vy + vz * vz);
    *u = cam[12] * x / *z + cam[14];
    *v = cam[13] * y / *z + cam[15];
    // Nearest pixel: u + 0.5 >= 0 where the point is inside, so truncation is floor; clamped first,
    // so the conversion is defined in every lane.
    float iu = *u + 0.5f, iv = *v + 0.5f;
    iu = iu > 0.0f ? iu : 0.0f;
    iu = iu < (float)(W - 1) ? iu : (float)(W - 1);
    iv = iv > 0.0f ? iv : 0.0f;
    iv = iv < (float)(H - 1) ? iv : (float)(H - 1);
    *nearest = (int)iv * W + (int)iu;
    return (*z > 1e-4f) & (*cosv > prm.min_cos) & (*u >= -0.5f) & (*v >= -0.5f) & (*u < W - 0.5f) & (*v < H - 0.5f);
}

// Adds frame fi's contribution at projected pixel (u, v) of a point bk_view_geometry accepted to
// its colour sum (sRGB, [0, 1]) and weight, if the frame's depth confirms it.
F3D_HD void bk_view_sample(const FrameView& f, int fi, const BakeParams& prm, float u, float v, int nearest, float z, float cosv,
                           float acc[3], float* wsum) {
    const int H = f.height, W = f.width;
    float d = f.depth[fi][nearest];
    if (!(d > 0.0f)) return;
    if (fabsf(z - d) > prm.depth_tol_abs + prm.depth_tol_rel * z) return;
    float w = bk_pow(cosv, prm.angle_power) / (z * z);
    int x0 = (int)floorf(u), y0 = (int)floorf(v);
    float tx = u - (float)x0, ty = v - (float)y0;
    int x1 = x0 + 1, y1 = y0 + 1;
    x0 = x0 < 0 ? 0 : (x0 > W - 1 ? W - 1 : x0);
    x1 = x1 < 0 ? 0 : (x1 > W - 1 ? W - 1 : x1);
    y0 = y0 < 0 ? 0 : (y0 > H - 1 ? H - 1 : y0);
    y1 = y1 < 0 ? 0 : (y1 > H - 1 ? H - 1 : y1);
    const uint8_t* img = f.rgb[fi];
    for (int c = 0; c < 3; ++c) {
        float top = bk_pixel(img, W, x0, y0, c) * (1 - tx) + bk_pixel(img, W, x1, y0, c) * tx;
        float bot = bk_pixel(img, W, x0, y1, c) * (1 - tx) + bk_pixel(img, W, x1, y1, c) * tx;
        acc[c] += w * ((top * (1 - ty) + bot * ty) * (1.0f / 255.0f));
    }
    *wsum += w;
}

// Adds frame fi's contribution to a surface point's colour sum (sRGB, [0, 1]) and weight, if it sees it.
F3D_HD void bk_shade_frame(const FrameView& f, int fi, const BakeParams& prm, const float p[3], const float n[3], float acc[3],
                           float* wsum) {
    float u, v, z, cosv;
    int nearest;
    if (bk_view_geometry(f.cameras + (int64_t)fi * kCameraFloats, f.width, f.height, prm, p[0], p[1], p[2], n[0], n[1], n[2],
                         &u, &v, &nearest, &z, &cosv))
        bk_view_sample(f, fi, prm, u, v, nearest, z, cosv, acc, wsum);
}

// Blended observed colour over the frames, in frame order (the CPU path runs the same sums
// frame-major per tile of texels); returns the total weight, colour in rgb when it is positive.
F3D_HD float bk_shade(const FrameView& f, const int32_t* frame_ids, int n_frames, const BakeParams& prm, const float p[3],
                      const float n[3], float rgb[3]) {
    float acc[3] = {0, 0, 0};
    float wsum = 0;
    for (int t = 0; t < n_frames; ++t) bk_shade_frame(f, frame_ids[t], prm, p, n, acc, &wsum);
    bk_finish_shade(acc, wsum, rgb);
    return wsum;
}

// Final texel values of a covered texel: observed colour where seen, else the attribute colour.
F3D_HD void bk_texel_values(float wsum, const float rgb[3], const float attr[5], uint8_t col[3], uint8_t mr[3], uint8_t* source) {
    for (int c = 0; c < 3; ++c) col[c] = bk_quantize(wsum > 0 ? rgb[c] : attr[c]);
    mr[0] = 255;
    mr[1] = bk_quantize(attr[3]);
    mr[2] = bk_quantize(attr[4]);
    *source = wsum > 0 ? 2 : 1;
}

// One dilation step for an empty texel: integer mean of its filled 8-neighbours; false if none.
F3D_HD bool bk_dilate(const uint8_t* col, const uint8_t* mr, const uint8_t* filled, int T, int x, int y, uint8_t oc[3], uint8_t om[3]) {
    int sc[3] = {0, 0, 0}, sm[3] = {0, 0, 0}, n = 0;
    for (int dy = -1; dy <= 1; ++dy) {
        int yy = y + dy;
        if (yy < 0 || yy >= T) continue;
        for (int dx = -1; dx <= 1; ++dx) {
            int xx = x + dx;
            if (xx < 0 || xx >= T || (dx == 0 && dy == 0)) continue;
            int64_t q = (int64_t)yy * T + xx;
            if (!filled[q]) continue;
            for (int c = 0; c < 3; ++c) {
                sc[c] += col[3 * q + c];
                sm[c] += mr[3 * q + c];
            }
            ++n;
        }
    }
    if (n == 0) return false;
    for (int c = 0; c < 3; ++c) {
        oc[c] = (uint8_t)((sc[c] + n / 2) / n);
        om[c] = (uint8_t)((sm[c] + n / 2) / n);
    }
    return true;
}

}  // namespace baking
}  // namespace fire3d
