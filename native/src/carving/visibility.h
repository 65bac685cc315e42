// Visibility counting for carving: how many depth frames saw each 3D point as free space, surface or
// occluded (backend.capture.observations.count_visibility, the same float32 arithmetic step by step,
// so the counts are identical).
//
// Per frame: a 3×4 projection P = K · T_cam_world[:3] (float32, row-major) and its depth image
// (metres, 0 = invalid). A point projects to (u·d, v·d, d) = P · (x, y, z, 1); in front of the camera
// (d > 1e-6) and inside the image it takes the nearest pixel's observed depth o > 0 and counts as
//   free      when d − o < −tol,
//   surface   when |d − o| ≤ tol,
//   occluded  when d − o > tol,      tol = base + per_m·o + per_m2·o².
// With normals (and each frame's camera centre), a frame counts for a point only where the point
// faces it: cos(normal, point → camera) > min_facing_cos, in double (backend.meshing.observed).
// Points run in parallel (chunks of points, every frame per chunk, so a chunk's counters stay in cache);
// a frame that cannot see any point of a chunk (judged from the chunk's bounding box) is skipped for it.
// Without normals, runs of 32 consecutive points are judged whole first: when the depth under the
// pixels of a run's box (min / max pyramids of each image) puts every point of it in front of the
// surface, or every point behind it, by more than the float32 slack, the run is counted at once.
// Compact runs (grid samples brick by brick) make this the common case; the counts stay identical.
#pragma once

#include <cstdint>

namespace fire3d {
namespace carving {

struct DepthFrames {
    const float* depth;            // packed depth images, each H_i × W_i, row-major
    const int64_t* depth_offsets;  // (N + 1) start of each frame's image in ``depth``
    const int32_t* sizes;          // (N, 2) H_i, W_i
    const float* projection;       // (N, 3, 4) float32
    const double* centres;         // (N, 3) camera centres in world coordinates (with normals only)
    int64_t count;                 // N
};

struct Margin {
    float base;
    float per_m;
    float per_m2;
};

// normals: (M, 3) or null; free, surface, occluded: (M) counters, overwritten.
void count_visibility_cpu(const float* points, const float* normals, double min_facing_cos, int64_t n_points,
                          const DepthFrames& frames, const Margin& margin, int32_t* free, int32_t* surface, int32_t* occluded);

}  // namespace carving
}  // namespace fire3d
