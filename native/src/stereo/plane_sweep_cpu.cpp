// CPU (OpenMP over planes) implementation of plane_sweep.h.
//
// Per plane and source: the source is warped row by row (the homography's per-row part computed once, float
// arithmetic), and the window sums of w, w² and w·r come from two separable passes of direct sums over rows
// and columns, all in float over grey levels centred on 128 (so sums of squares do not lose the low bits that
// the variance is made of). Every step walks memory in order and the inner loops vectorise; this is about
// ten times cheaper per sample than integral images in double with a division per pixel.
#include "stereo/plane_sweep.h"

#include <algorithm>
#include <cmath>

namespace fire3d {
namespace stereo {
namespace {

constexpr float kCentre = 128.0f;  // grey levels are centred before products: ZNCC does not change

// Column sums over clipped windows of `r` rows each side, for three (H, W) channels at once.
void vertical_sums(const float* a, const float* b, const float* c, int H, int W, int r, float* va, float* vb,
                   float* vc) {
    for (int y = 0; y < H; ++y) {
        const int y0 = std::max(y - r, 0), y1 = std::min(y + r + 1, H);
        float* oa = va + (size_t)y * W;
        float* ob = vb + (size_t)y * W;
        float* oc = vc + (size_t)y * W;
        std::fill(oa, oa + W, 0.0f);
        std::fill(ob, ob + W, 0.0f);
        std::fill(oc, oc + W, 0.0f);
        for (int k = y0; k < y1; ++k) {
            const float* ra = a + (size_t)k * W;
            const float* rb = b + (size_t)k * W;
            const float* rc = c + (size_t)k * W;
            for (int x = 0; x < W; ++x) {
                oa[x] += ra[x];
                ob[x] += rb[x];
                oc[x] += rc[x];
            }
        }
    }
}

// Row sums over clipped windows of `r` columns each side, of one row: shifted whole-row adds (these
// vectorise), then the clipped windows at both ends.
inline void horizontal_sums(const float* in, int W, int r, float* out) {
    const int x0 = std::min(r, W), x1 = std::max(W - r, x0);  // windows fully inside: [x0, x1)
    for (int x = x0; x < x1; ++x) out[x] = in[x - r];
    for (int k = 1 - r; k <= r; ++k)
        for (int x = x0; x < x1; ++x) out[x] += in[x + k];
    auto clipped = [&](int x) {
        float sum = 0.0f;
        for (int k = std::max(x - r, 0); k < std::min(x + r + 1, W); ++k) sum += in[k];
        out[x] = sum;
    };
    for (int x = 0; x < x0; ++x) clipped(x);
    for (int x = x1; x < W; ++x) clipped(x);
}

}  // namespace

std::vector<float> plane_sweep_cpu(const SweepImages& im, const SweepParams& prm) {
    const int H = im.height, W = im.width, S = im.n_sources, D = im.n_planes;
    const size_t HW = (size_t)H * W;
    const int r = prm.window / 2;
    const int keep = std::min(std::max(prm.keep, 1), S);
    std::vector<float> out((size_t)D * HW);

    // Reference: centred grey, window pixel count, mean and standard deviation (double: once per call).
    std::vector<float> ref(HW), inv_n(HW), mu_r(HW), sd_r(HW);
    for (size_t i = 0; i < HW; ++i) ref[i] = im.reference[i] - kCentre;
    for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
            const int y0 = std::max(y - r, 0), y1 = std::min(y + r + 1, H);
            const int x0 = std::max(x - r, 0), x1 = std::min(x + r + 1, W);
            double sum = 0.0, sq = 0.0;
            for (int v = y0; v < y1; ++v)
                for (int u = x0; u < x1; ++u) {
                    const double g = ref[(size_t)v * W + u];
                    sum += g;
                    sq += g * g;
                }
            const double n = (double)(y1 - y0) * (x1 - x0), m = sum / n;
            const size_t i = (size_t)y * W + x;
            inv_n[i] = (float)(1.0 / n);
            mu_r[i] = (float)m;
            sd_r[i] = (float)std::sqrt(std::max(sq / n - m * m, 0.0));
        }
    // The source images centred too (bilinear interpolation commutes with the shift).
    std::vector<float> sources((size_t)S * HW);
    for (size_t i = 0; i < sources.size(); ++i) sources[i] = im.sources[i] - kCentre;

#pragma omp parallel
    {
        std::vector<float> w(HW), w2(HW), wr(HW), va(HW), vb(HW), vc(HW), costs((size_t)S * HW);
        std::vector<float> ha(W), hb(W), hc(W), us(W), vs(W);
        std::vector<unsigned char> ok(W);
        std::vector<unsigned char> inside(HW);
        std::vector<float> pick(S);
#pragma omp for schedule(dynamic)
        for (int d = 0; d < D; ++d) {
            for (int s = 0; s < S; ++s) {
                const double* h = im.homographies + ((size_t)s * D + d) * 9;
                const float* src = sources.data() + (size_t)s * HW;
                const float h0 = (float)h[0], h3 = (float)h[3], h6 = (float)h[6];
                for (int y = 0; y < H; ++y) {
                    const float bx = (float)(h[1] * y + h[2]), by = (float)(h[4] * y + h[5]),
                                bz = (float)(h[7] * y + h[8]);
                    // Source coordinates of the row first (vectorises), then the bilinear lookups.
                    for (int x = 0; x < W; ++x) {
                        const float zz = h6 * x + bz;
                        const float q = 1.0f / (zz > 1e-12f ? zz : 1.0f);
                        const float u = (h0 * x + bx) * q, v = (h3 * x + by) * q;
                        ok[x] = (zz > 1e-12f && u >= -0.5f && u <= W - 0.5f && v >= -0.5f && v <= H - 0.5f) ? 1 : 0;
                        // Behind the camera: the first pixel (the cost is 2 there anyway).
                        us[x] = zz > 1e-12f ? std::min(std::max(u, 0.0f), (float)(W - 1)) : 0.0f;
                        vs[x] = zz > 1e-12f ? std::min(std::max(v, 0.0f), (float)(H - 1)) : 0.0f;
                    }
                    const size_t row = (size_t)y * W;
                    for (int x = 0; x < W; ++x) {
                        const float u = us[x], v = vs[x];
                        const int x0 = std::min((int)u, std::max(W - 2, 0)), y0 = std::min((int)v, std::max(H - 2, 0));
                        const int x1 = std::min(x0 + 1, W - 1), y1 = std::min(y0 + 1, H - 1);
                        const float fx = u - x0, fy = v - y0;
                        const float* r0 = src + (size_t)y0 * W;
                        const float* r1 = src + (size_t)y1 * W;
                        const float top = r0[x0] + (r0[x1] - r0[x0]) * fx;
                        const float bottom = r1[x0] + (r1[x1] - r1[x0]) * fx;
                        w[row + x] = top + (bottom - top) * fy;
                        inside[row + x] = ok[x];
                    }
                    for (int x = 0; x < W; ++x) {
                        w2[row + x] = w[row + x] * w[row + x];
                        wr[row + x] = w[row + x] * ref[row + x];
                    }
                }
                vertical_sums(w.data(), w2.data(), wr.data(), H, W, r, va.data(), vb.data(), vc.data());
                float* c = costs.data() + (size_t)s * HW;
                for (int y = 0; y < H; ++y) {
                    const size_t row = (size_t)y * W;
                    horizontal_sums(va.data() + row, W, r, ha.data());
                    horizontal_sums(vb.data() + row, W, r, hb.data());
                    horizontal_sums(vc.data() + row, W, r, hc.data());
                    for (int x = 0; x < W; ++x) {
                        const size_t i = row + x;
                        const float m = ha[x] * inv_n[i];
                        const float sd = std::sqrt(std::max(hb[x] * inv_n[i] - m * m, 0.0f));
                        const float cov = hc[x] * inv_n[i] - m * mu_r[i];
                        const float ncc = cov / (sd * sd_r[i] + 1e-3f);
                        const float cost = std::min(std::max(1.0f - ncc, 0.0f), 2.0f);
                        c[i] = inside[i] ? cost : 2.0f;
                    }
                }
            }
            float* o = out.data() + (size_t)d * HW;
            for (size_t i = 0; i < HW; ++i) {
                // Insertion sort of S (a handful of) costs; the `keep` cheapest are averaged.
                for (int s = 0; s < S; ++s) {
                    const float v = costs[(size_t)s * HW + i];
                    int k = s;
                    while (k > 0 && pick[k - 1] > v) {
                        pick[k] = pick[k - 1];
                        --k;
                    }
                    pick[k] = v;
                }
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
