#include "carving/visibility.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <vector>

namespace fire3d {
namespace carving {

namespace {

// Pixel bounds, camera depth range and sidedness of an axis-aligned box (lo = box[0], hi = box[1])
// in one frame, from its 8 corners: projection keeps a convex set in front of the camera convex, so
// the corners bound the pixels of every point inside.
struct BoxView {
    double umin, umax, vmin, vmax, dmin, dmax;
};

BoxView view_of_box(const double box[2][3], const float* P) {
    BoxView b{INFINITY, -INFINITY, INFINITY, -INFINITY, INFINITY, -INFINITY};
    // P · (corner, 1) as the lower corner's image plus the edges' images that the corner adds.
    double base[3], edge[3][3];
    for (int r = 0; r < 3; ++r) {
        const float* row = P + 4 * r;
        base[r] = row[0] * box[0][0] + row[1] * box[0][1] + row[2] * box[0][2] + row[3];
        for (int a = 0; a < 3; ++a) edge[a][r] = row[a] * (box[1][a] - box[0][a]);
    }
    for (int corner = 0; corner < 8; ++corner) {
        double q[3] = {base[0], base[1], base[2]};
        for (int a = 0; a < 3; ++a)
            if (corner >> a & 1)
                for (int r = 0; r < 3; ++r) q[r] += edge[a][r];
        const double d = q[2], inv = 1.0 / d;
        b.dmin = std::min(b.dmin, d);
        b.dmax = std::max(b.dmax, d);
        b.umin = std::min(b.umin, q[0] * inv);
        b.umax = std::max(b.umax, q[0] * inv);
        b.vmin = std::min(b.vmin, q[1] * inv);
        b.vmax = std::max(b.vmax, q[1] * inv);
    }
    return b;
}

// Whether every point of the box is behind the camera or projects outside the image (a pixel of slack).
bool outside_view(const BoxView& b, int w, int h) {
    if (b.dmax < -1e-3) return true;  // wholly behind the camera
    if (b.dmin < 1e-3) return false;  // straddles the camera plane: no pixel bound from the corners
    return b.umax < -1.5 || b.umin > w + 0.5 || b.vmax < -1.5 || b.vmin > h + 0.5;
}

// Min and max depth over pixel rectangles of one frame: the image itself for small rectangles, and
// pyramids of 4×4, 8×8, … block minima and maxima for larger ones (a block superset of the
// rectangle: its minimum is no larger and its maximum no smaller than the rectangle's, which keeps
// the whole-run tests below conservative). Invalid pixels (0, negative, NaN, infinite) count as 0,
// so a minimum > 0 means every pixel is valid.
inline float valid_or_zero(float o) { return o > 0.0f && std::isfinite(o) ? o : 0.0f; }

class DepthRange {
  public:
    static constexpr int kFirstLevel = 2;
    static constexpr int kScanArea = 96;  // rectangles up to this many pixels are scanned directly

    DepthRange(const float* depth, int w, int h) : depth_(depth), w_(w), h_(h) {
        int lw = w, lh = h;
        const float* prev_min = depth;
        const float* prev_max = depth;
        for (int level = 1; (lw > 1 || lh > 1) && level < 16; ++level) {
            const int nw = (lw + 1) / 2, nh = (lh + 1) / 2;
            Level l{nw, nh, std::vector<float>((size_t)nw * nh), std::vector<float>((size_t)nw * nh)};
            for (int y = 0; y < nh; ++y)
                for (int x = 0; x < nw; ++x) {
                    float mn = INFINITY, mx = -INFINITY;
                    for (int dy = 0; dy < 2; ++dy)
                        for (int dx = 0; dx < 2; ++dx) {
                            const int sx = 2 * x + dx, sy = 2 * y + dy;
                            if (sx >= lw || sy >= lh) continue;
                            const size_t at = (size_t)sy * lw + sx;
                            mn = std::min(mn, level == 1 ? valid_or_zero(prev_min[at]) : prev_min[at]);
                            mx = std::max(mx, level == 1 ? valid_or_zero(prev_max[at]) : prev_max[at]);
                        }
                    l.min[(size_t)y * nw + x] = mn;
                    l.max[(size_t)y * nw + x] = mx;
                }
            levels_.push_back(std::move(l));
            prev_min = levels_.back().min.data();
            prev_max = levels_.back().max.data();
            lw = nw;
            lh = nh;
        }
    }

    // Bounds over pixels [x0, x1] × [y0, y1] (inside the image).
    void bounds(int x0, int x1, int y0, int y1, float& mn, float& mx) const {
        mn = INFINITY;
        mx = -INFINITY;
        if ((int64_t)(x1 - x0 + 1) * (y1 - y0 + 1) <= kScanArea) {
            for (int y = y0; y <= y1; ++y)
                for (int x = x0; x <= x1; ++x) {
                    const float o = valid_or_zero(depth_[(size_t)y * w_ + x]);
                    mn = std::min(mn, o);
                    mx = std::max(mx, o);
                }
            return;
        }
        int level = kFirstLevel;
        while ((x1 >> level) - (x0 >> level) > 2 || (y1 >> level) - (y0 >> level) > 2) ++level;
        if (level > (int)levels_.size()) level = (int)levels_.size();
        const Level& l = levels_[level - 1];
        for (int by = y0 >> level; by <= std::min(y1 >> level, l.h - 1); ++by)
            for (int bx = x0 >> level; bx <= std::min(x1 >> level, l.w - 1); ++bx) {
                mn = std::min(mn, l.min[(size_t)by * l.w + bx]);
                mx = std::max(mx, l.max[(size_t)by * l.w + bx]);
            }
    }

  private:
    struct Level {
        int w, h;
        std::vector<float> min, max;
    };
    const float* depth_;
    int w_, h_;
    std::vector<Level> levels_;
};

}  // namespace

void count_visibility_cpu(const float* points, const float* normals, double min_facing_cos, int64_t n_points,
                          const DepthFrames& frames, const Margin& margin, int32_t* free, int32_t* surface, int32_t* occluded) {
    constexpr int64_t kChunk = 2048;
    // Consecutive points (callers pass grid samples in order: runs along a grid column) tested as one
    // box first: when the depth under its pixels says every point of it is free, or every point
    // occluded, by a clear margin, they are counted without classifying each. Skipped with normals
    // (the facing test is per point).
    constexpr int64_t kRun = 32;
    // Slack for the float32 arithmetic of the per-point test (metres, pixels): a run is only counted
    // whole when no point of it could come out differently.
    constexpr double kDepthSlack = 5e-4, kPixelSlack = 0.01;
    const int64_t chunks = (n_points + kChunk - 1) / kChunk;

    const bool whole_runs = !normals && margin.base >= 0.0f && margin.per_m >= 0.0f && margin.per_m2 >= 0.0f;
    std::vector<DepthRange> ranges;
    if (whole_runs) {
        ranges.reserve(frames.count);
        for (int64_t f = 0; f < frames.count; ++f)
            ranges.emplace_back(frames.depth + frames.depth_offsets[f], frames.sizes[2 * f + 1], frames.sizes[2 * f]);
    }
    // o − tol(o) must grow with the observed depth o for the minimum depth to bound the free test.
    const double tol_growth_limit = margin.per_m2 > 0 ? (1.0 - margin.per_m) / (2.0 * margin.per_m2) : INFINITY;
    auto tol_of = [&](double o) { return margin.base + margin.per_m * o + margin.per_m2 * o * o; };

#pragma omp parallel for schedule(dynamic, 4)
    for (int64_t c = 0; c < chunks; ++c) {
        const int64_t lo = c * kChunk, hi = std::min(n_points, lo + kChunk);
        std::fill(free + lo, free + hi, 0);
        std::fill(surface + lo, surface + hi, 0);
        std::fill(occluded + lo, occluded + hi, 0);
        double box[2][3] = {{INFINITY, INFINITY, INFINITY}, {-INFINITY, -INFINITY, -INFINITY}};
        const int64_t n_runs = (hi - lo + kRun - 1) / kRun;
        double run_boxes[kChunk / kRun][2][3];
        for (int64_t r = 0; r < n_runs; ++r) {
            double(&rb)[2][3] = run_boxes[r];
            for (int a = 0; a < 3; ++a) {
                rb[0][a] = INFINITY;
                rb[1][a] = -INFINITY;
            }
            for (int64_t i = lo + r * kRun; i < std::min(hi, lo + (r + 1) * kRun); ++i)
                for (int a = 0; a < 3; ++a) {
                    rb[0][a] = std::min(rb[0][a], (double)points[3 * i + a]);
                    rb[1][a] = std::max(rb[1][a], (double)points[3 * i + a]);
                }
            for (int a = 0; a < 3; ++a) {
                box[0][a] = std::min(box[0][a], rb[0][a]);
                box[1][a] = std::max(box[1][a], rb[1][a]);
            }
        }
        for (int64_t f = 0; f < frames.count; ++f) {
            const float* P = frames.projection + 12 * f;
            const float* depth = frames.depth + frames.depth_offsets[f];
            const int h = frames.sizes[2 * f], w = frames.sizes[2 * f + 1];
            const float fw = (float)w, fh = (float)h;
            if (outside_view(view_of_box(box, P), w, h)) continue;  // no point of the chunk can land in the image
            for (int64_t r = 0; r < n_runs; ++r) {
                const int64_t run_lo = lo + r * kRun, run_hi = std::min(hi, run_lo + kRun);
                const BoxView b = view_of_box(run_boxes[r], P);
                if (outside_view(b, w, h)) continue;
                if (whole_runs && b.dmin > 1e-3) {
                    const int x0 = (int)std::floor(b.umin + 0.5 - kPixelSlack), x1 = (int)std::floor(b.umax + 0.5 + kPixelSlack);
                    const int y0 = (int)std::floor(b.vmin + 0.5 - kPixelSlack), y1 = (int)std::floor(b.vmax + 0.5 + kPixelSlack);
                    if (x0 >= 0 && y0 >= 0 && x1 < w && y1 < h) {
                        float mn, mx;
                        ranges[f].bounds(x0, x1, y0, y1, mn, mx);
                        if (mn > 0.0f) {
                            int32_t* whole = nullptr;
                            if (mx < tol_growth_limit && b.dmax + kDepthSlack < mn - tol_of(mn) - kDepthSlack)
                                whole = free;
                            else if (b.dmin - kDepthSlack > mx + tol_of(mx) + kDepthSlack)
                                whole = occluded;
                            if (whole) {
                                for (int64_t i = run_lo; i < run_hi; ++i) ++whole[i];
                                continue;
                            }
                        }
                    }
                }
                for (int64_t i = run_lo; i < run_hi; ++i) {
                    const float x = points[3 * i], y = points[3 * i + 1], z = points[3 * i + 2];
                    // Same operation order as the NumPy reference (no contraction: -ffp-contract=off).
                    const float d = P[8] * x + P[9] * y + P[10] * z + P[11];
                    if (!(d > 1e-6f)) continue;
                    if (normals) {
                        const double* cc = frames.centres + 3 * f;
                        const double tx = cc[0] - (double)x, ty = cc[1] - (double)y, tz = cc[2] - (double)z;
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
}

}  // namespace carving
}  // namespace fire3d
