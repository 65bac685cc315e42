// Plane-sweep stereo matching cost for one reference image against several source images.
//
// Contract: grey images are float32, C-order, all H x W. For each source s and plane d,
// homographies[(s * D + d) * 9 ...] (row-major 3x3, float64) maps a reference pixel (u, v, 1) to the
// source's homogeneous pixel; a non-positive third coordinate means the plane point lies behind the
// source camera. The source is sampled bilinearly at that point (coordinates clamped to the image,
// like torch's grid_sample padding "border"), and the matching cost at a reference pixel is
// 1 - ZNCC over a window x window neighbourhood clipped to the image (eps 1e-3 on the product of
// standard deviations), clamped to [0, 2]; a pixel whose own projection falls outside the source or
// behind it costs 2. Per plane and pixel the `keep` cheapest sources are averaged (occlusion-robust).
// Output: (D, H, W) float32 costs. Same arithmetic as the torch path of backend.capture.rgb.stereo.
#pragma once

#include <cstdint>
#include <vector>

namespace fire3d {
namespace stereo {

struct SweepImages {
    const float* reference;     // (H, W)
    const float* sources;       // (S, H, W)
    const double* homographies; // (S, D, 3, 3)
    int height, width, n_sources, n_planes;
};

struct SweepParams {
    int window = 5;  // odd side of the ZNCC window
    int keep = 2;    // cheapest sources averaged per plane and pixel (1..S)
};

std::vector<float> plane_sweep_cpu(const SweepImages& images, const SweepParams& params);

}  // namespace stereo
}  // namespace fire3d
