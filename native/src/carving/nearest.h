// Exact nearest-neighbour queries of many points against one point set (a k-d tree, CPU, all cores).
//
// For each query q the answer is the point p minimising (|q − p|², index): ties go to the lowest
// index, so the answer depends on nothing but q and the point set (not on the query order, the
// thread count or what else is queried in the same call). Distances are computed in double as
// ((q0 − p0)² + (q1 − p1)²) + (q2 − p2)², the order SciPy's cKDTree uses, so the distances are the
// same numbers cKDTree returns. With a finite ``max_distance`` only points with |q − p| <
// max_distance count; a query with none gets distance +inf and index N.
//
// Queries run in chunks of consecutive queries, one chunk per thread at a time; each query starts
// with the previous query's answer as its bound (neighbouring grid samples have nearby nearest
// points), which prunes most of the tree; a bounded query searches unbounded and then applies the
// bound (the same answer, and cheaper than a bounded search that finds nothing).
#pragma once

#include <cstdint>

namespace fire3d {
namespace carving {

void nearest_cpu(const double* points, int64_t n_points, const float* queries, int64_t n_queries, double max_distance,
                 double* distance, int64_t* index);

}  // namespace carving
}  // namespace fire3d
