// Quadric edge-collapse decimation that keeps closed meshes closed and 2-manifold, batched over objects.
//
// Per object b: a triangle mesh (vertices, faces with indices local to the object) and a face budget.
// Edges collapse cheapest first by the Garland–Heckbert quadric error (area-weighted face planes),
// each to the point minimising its error (the better endpoint or the midpoint when that point is
// ill-conditioned). A collapse is taken only when
//   - the edge is shared by exactly two faces, its endpoints have exactly those two faces' third
//     vertices as common neighbours and their links share no edge (the link condition: the surface
//     stays a 2-manifold without twin faces, and a closed mesh stays closed),
//   - no remaining face around it turns by more than ~78° or collapses to zero area (no fold-overs),
//   - the object keeps at least 4 faces (a tetrahedron);
// until the object has at most its budget of faces or no edge can collapse. Faces keep their
// winding (outward stays outward). Ties break by vertex index, so results are deterministic and an
// object's result does not depend on the others in its batch. Objects run in parallel (one per
// thread); there is no CUDA path (the meshes are small and the work is sequential per object).
#pragma once

#include <cstdint>
#include <vector>

#include "common.h"

namespace fire3d {
namespace meshing {

struct DecimateBatch {
    const float* vertices;          // packed (sum V, 3)
    const int32_t* faces;           // packed (sum F, 3), indices local to each object
    const int64_t* vertex_offsets;  // (B + 1)
    const int64_t* face_offsets;    // (B + 1)
    const int64_t* max_faces;       // (B) face budget per object
    int64_t count;                  // B
};

struct DecimateParams {
    double min_normal_cos = 0.2;  // a collapse may not turn a remaining face's normal further than this
};

struct DecimateResult {
    std::vector<float> vertices;          // packed (sum V', 3), only vertices still referenced, in input order
    std::vector<int32_t> faces;           // packed (sum F', 3), surviving faces in input order
    std::vector<int64_t> vertex_offsets;  // (B + 1)
    std::vector<int64_t> face_offsets;    // (B + 1)
};

DecimateResult decimate_cpu(const DecimateBatch& meshes, const DecimateParams& params, Progress* progress);

}  // namespace meshing
}  // namespace fire3d
