// CPU (OpenMP over planes) implementation of plane_sweep.h: box sums by integral images, so every
// pixel and plane costs the same whatever the window.
#include "stereo/plane_sweep.h"

#include <algorithm>
#include <cmath>

namespace fire3d {
namespace stereo {
namespace {

// Integral image of (H, W) values with a zero first row and column: (H + 1) x (W + 1).
void integrate(const float* a, const float* b, int H, int W, std::vector<double>& out) {
    out.assign((size_t)(H + 1) * (W + 1), 0.0);
    for (int y = 0; y < H; ++y) {
        double row = 0.0;
        for (int x = 0; x < W; ++x) {
            const size_t i = (size_t)y * W + x;
            row += b ? (double)a[i] * b[i] : (double)a[i];
            out[(size_t)(y + 1) * (W + 1) + x + 1] = out[(size_t)y * (W + 1) + x + 1] + row;
        }
    }
}

struct Rect {
    int y0, y1, x0, x1;  // inclusive-exclusive, clipped
    double n;
};

inline Rect window_at(int y, int x, int r, int H, int W) {
    Rect w{std::max(y - r, 0), std::min(y + r + 1, H), std::max(x - r, 0), std::min(x + r + 1, W), 0.0};
    w.n = (double)(w.y1 - w.y0) * (w.x1 - w.x0);
    return w;
}

inline double box(const std::vector<double>& I, const Rect& w, int W) {
    const size_t s = (size_t)W + 1;
    return I[(size_t)w.y1 * s + w.x1] - I[(size_t)w.y0 * s + w.x1] - I[(size_t)w.y1 * s + w.x0] + I[(size_t)w.y0 * s + w.x0];
}

inline float bilinear(const float* img, int H, int W, double u, double v) {
    u = std::min(std::max(u, 0.0), (double)(W - 1));
    v = std::min(std::max(v, 0.0), (double)(H - 1));
    const int x0 = std::min((int)u, W - 2 < 0 ? 0 : W - 2), y0 = std::min((int)v, H - 2 < 0 ? 0 : H - 2);
    const int x1 = std::min(x0 + 1, W - 1), y1 = std::min(y0 + 1, H - 1);
    const float fx = (float)(u - x0), fy = (float)(v - y0);
    const float top = img[(size_t)y0 * W + x0] * (1 - fx) + img[(size_t)y0 * W + x1] * fx;
    const float bottom = img[(size_t)y1 * W + x0] * (1 - fx) + img[(size_t)y1 * W + x1] * fx;
    return top * (1 - fy) + bottom * fy;
}

}  // namespace

std::vector<float> plane_sweep_cpu(const SweepImages& im, const SweepParams& prm) {
    const int H = im.height, W = im.width, S = im.n_sources, D = im.n_planes;
    const size_t HW = (size_t)H * W;
    const int r = prm.window / 2;
    const int keep = std::min(std::max(prm.keep, 1), S);
    std::vector<float> out((size_t)D * HW);

    std::vector<double> ref_sum, ref_sq;
    integrate(im.reference, nullptr, H, W, ref_sum);
    integrate(im.reference, im.reference, H, W, ref_sq);
    std::vector<float> mu_r(HW), sd_r(HW);
    for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
            const Rect w = window_at(y, x, r, H, W);
            const double m = box(ref_sum, w, W) / w.n;
            mu_r[(size_t)y * W + x] = (float)m;
            sd_r[(size_t)y * W + x] = (float)std::sqrt(std::max(box(ref_sq, w, W) / w.n - m * m, 0.0));
        }

#pragma omp parallel
    {
        std::vector<float> warped(HW), costs((size_t)S * HW);
        std::vector<unsigned char> inside(HW);
        std::vector<double> s_sum, s_sq, s_cross;
        std::vector<float> pick(S);
#pragma omp for schedule(dynamic)
        for (int d = 0; d < D; ++d) {
            for (int s = 0; s < S; ++s) {
                const double* h = im.homographies + ((size_t)s * D + d) * 9;
                const float* src = im.sources + (size_t)s * HW;
                for (int y = 0; y < H; ++y)
                    for (int x = 0; x < W; ++x) {
                        const double zx = h[0] * x + h[1] * y + h[2];
                        const double zy = h[3] * x + h[4] * y + h[5];
                        const double zz = h[6] * x + h[7] * y + h[8];
                        const size_t i = (size_t)y * W + x;
                        if (zz <= 1e-12) {
                            inside[i] = 0;
                            warped[i] = src[0];
                            continue;
                        }
                        const double u = zx / zz, v = zy / zz;
                        inside[i] = (u >= -0.5 && u <= W - 0.5 && v >= -0.5 && v <= H - 0.5) ? 1 : 0;
                        warped[i] = bilinear(src, H, W, u, v);
                    }
                integrate(warped.data(), nullptr, H, W, s_sum);
                integrate(warped.data(), warped.data(), H, W, s_sq);
                integrate(warped.data(), im.reference, H, W, s_cross);
                float* c = costs.data() + (size_t)s * HW;
                for (int y = 0; y < H; ++y)
                    for (int x = 0; x < W; ++x) {
                        const size_t i = (size_t)y * W + x;
                        if (!inside[i]) {
                            c[i] = 2.0f;
                            continue;
                        }
                        const Rect w = window_at(y, x, r, H, W);
                        const double m = box(s_sum, w, W) / w.n;
                        const double sd = std::sqrt(std::max(box(s_sq, w, W) / w.n - m * m, 0.0));
                        const double cov = box(s_cross, w, W) / w.n - m * mu_r[i];
                        const double ncc = cov / (sd * sd_r[i] + 1e-3);
                        c[i] = (float)std::min(std::max(1.0 - ncc, 0.0), 2.0);
                    }
            }
            float* o = out.data() + (size_t)d * HW;
            for (size_t i = 0; i < HW; ++i) {
                for (int s = 0; s < S; ++s) pick[s] = costs[(size_t)s * HW + i];
                std::partial_sort(pick.begin(), pick.begin() + keep, pick.end());
                float total = 0.0f;
                for (int k = 0; k < keep; ++k) total += pick[k];
                o[i] = total / keep;
            }
        }
    }
    return out;
}

}  // namespace stereo
}  // namespace fire3d
