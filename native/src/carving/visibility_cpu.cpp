#include "carving/visibility.h"

#include <omp.h>

#include <algorithm>
#include <cmath>

namespace fire3d {
namespace carving {

namespace {

// Whether every point of the axis-aligned box (lo = box[0], hi = box[1]) is behind the camera or
// projects outside the image, judged from its 8 corners with a pixel of slack (projection keeps a
// convex set in front of the camera convex, so the corners bound the points' pixels).
bool chunk_outside_view(const double box[2][3], const float* P, int w, int h) {
    double umin = INFINITY, umax = -INFINITY, vmin = INFINITY, vmax = -INFINITY, dmin = INFINITY, dmax = -INFINITY;
    for (int corner = 0; corner < 8; ++corner) {
        const double x = box[corner & 1][0], y = box[(corner >> 1) & 1][1], z = box[(corner >> 2) & 1][2];
        const double d = P[8] * x + P[9] * y + P[10] * z + P[11];
        dmin = std::min(dmin, d);
        dmax = std::max(dmax, d);
        const double u = (P[0] * x + P[1] * y + P[2] * z + P[3]) / d, v = (P[4] * x + P[5] * y + P[6] * z + P[7]) / d;
        umin = std::min(umin, u);
        umax = std::max(umax, u);
        vmin = std::min(vmin, v);
        vmax = std::max(vmax, v);
    }
    if (dmax < -1e-3) return true;  // wholly behind the camera
    if (dmin < 1e-3) return false;  // straddles the camera plane: no pixel bound from the corners
    return umax < -1.5 || umin > w + 0.5 || vmax < -1.5 || vmin > h + 0.5;
}

}  // namespace

void count_visibility_cpu(const float* points, const float* normals, double min_facing_cos, int64_t n_points,
                          const DepthFrames& frames, const Margin& margin, int32_t* free, int32_t* surface, int32_t* occluded) {
    constexpr int64_t kChunk = 2048;
    const int64_t chunks = (n_points + kChunk - 1) / kChunk;
#pragma omp parallel for schedule(dynamic, 4)
    for (int64_t c = 0; c < chunks; ++c) {
        const int64_t lo = c * kChunk, hi = std::min(n_points, lo + kChunk);
        std::fill(free + lo, free + hi, 0);
        std::fill(surface + lo, surface + hi, 0);
        std::fill(occluded + lo, occluded + hi, 0);
        double box[2][3] = {{INFINITY, INFINITY, INFINITY}, {-INFINITY, -INFINITY, -INFINITY}};
        for (int64_t i = lo; i < hi; ++i)
            for (int a = 0; a < 3; ++a) {
                box[0][a] = std::min(box[0][a], (double)points[3 * i + a]);
                box[1][a] = std::max(box[1][a], (double)points[3 * i + a]);
            }
        for (int64_t f = 0; f < frames.count; ++f) {
            const float* P = frames.projection + 12 * f;
            const float* depth = frames.depth + frames.depth_offsets[f];
            const int h = frames.sizes[2 * f], w = frames.sizes[2 * f + 1];
            const float fw = (float)w, fh = (float)h;
            if (chunk_outside_view(box, P, w, h)) continue;  // no point of the chunk can land in the image
            for (int64_t i = lo; i < hi; ++i) {
                const float x = points[3 * i], y = points[3 * i + 1], z = points[3 * i + 2];
                // Same operation order as the NumPy reference (no contraction: -ffp-contract=off).
                const float d = P[8] * x + P[9] * y + P[10] * z + P[11];
                if (!(d > 1e-6f)) continue;
                if (normals) {
                    const double* c = frames.centres + 3 * f;
                    const double tx = c[0] - (double)x, ty = c[1] - (double)y, tz = c[2] - (double)z;
                    const double dot = tx * normals[3 * i] + ty * normals[3 * i + 1] + tz * normals[3 * i + 2];
                    const double len = std::sqrt(tx * tx + ty * ty + tz * tz);
                    if (!(dot / std::max(len, 1e-9) > min_facing_cos)) continue;
                }
                const float inv_d = 1.0f / d;
                const float u = std::floor((P[0] * x + P[1] * y + P[2] * z + P[3]) * inv_d + 0.5f);
                const float v = std::floor((P[4] * x + P[5] * y + P[6] * z + P[7]) * inv_d + 0.5f);
                if (!(u >= 0.0f && u < fw && v >= 0.0f && v < fh)) continue;
                const float observed = depth[(int64_t)v * w + (int64_t)u];
                if (!(observed > 0.0f)) continue;
                const float gap = d - observed;
                const float tol = margin.base + margin.per_m * observed + margin.per_m2 * observed * observed;
                if (gap < -tol) {
                    ++free[i];
                } else if (gap > tol) {
                    ++occluded[i];
                } else {
                    ++surface[i];
                }
            }
        }
    }
}

}  // namespace carving
}  // namespace fire3d
