// Exact nearest-neighbour queries of many points against one point set (a k-d tree, CPU, all cores).
//
// For each query q the answer is the point p minimising (|q − p|², index): ties go to the lowest
// index, so the answer depends on nothing but q and the point set (not on the query order, the
// thread count or what else is queried in the same call). Distances are computed in double as
// ((q0 − p0)² + (q1 − p1)²) + (q2 − p2)², the order SciPy's cKDTree uses, so the distances are the
// same numbers cKDTree returns. With a finite bound (``max_distance``: one for all queries, or one
// per query) only points with |q − p| < bound count; a query with none gets distance +inf and
// index N.
//
// Queries run in chunks of consecutive queries, one chunk per thread at a time; each query starts
// from the tighter of its bound and the previous query's answer (neighbouring grid samples have
// nearby nearest points), which prunes most of the tree. A tight bound makes a query that finds
// nothing cheap: the tree is searched only within it, and not at all when a bit grid of the cells
// that hold points has none within it (grids of cells 1, 2, 4, … times the smallest bound; a query
// reads the finest whose cells are at least its bound, so it looks at 2-3 cells per axis).
#pragma once

#include <cstdint>

namespace fire3d {
namespace carving {

// max_distance: n_bounds = 1 (one bound for every query) or n_queries values, each >= 0 or +inf.
void nearest_cpu(const double* points, int64_t n_points, const float* queries, int64_t n_queries,
                 const double* max_distance, int64_t n_bounds, double* distance, int64_t* index);

}  // namespace carving
}  // namespace fire3d
