#include "carving/nearest.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <vector>

namespace fire3d {
namespace carving {
namespace {

constexpr int kLeafSize = 12;

struct Node {
    double lo[3], hi[3];  // bounding box of the node's points
    int64_t begin, end;   // range in the tree's permuted point order
    int64_t left = -1, right = -1;
};

struct Tree {
    std::vector<Node> nodes;
    std::vector<int64_t> order;  // permuted point indices
    std::vector<double> xyz;     // points in tree order (cache-friendly leaves)
};

int64_t build(Tree& t, const double* p, int64_t begin, int64_t end) {
    Node n;
    n.begin = begin;
    n.end = end;
    for (int a = 0; a < 3; ++a) {
        n.lo[a] = std::numeric_limits<double>::infinity();
        n.hi[a] = -std::numeric_limits<double>::infinity();
    }
    for (int64_t i = begin; i < end; ++i)
        for (int a = 0; a < 3; ++a) {
            n.lo[a] = std::min(n.lo[a], p[3 * t.order[i] + a]);
            n.hi[a] = std::max(n.hi[a], p[3 * t.order[i] + a]);
        }
    const int64_t id = (int64_t)t.nodes.size();
    t.nodes.push_back(n);
    if (end - begin > kLeafSize) {
        int axis = 0;
        for (int a = 1; a < 3; ++a)
            if (n.hi[a] - n.lo[a] > n.hi[axis] - n.lo[axis]) axis = a;
        const int64_t mid = begin + (end - begin) / 2;
        std::nth_element(t.order.begin() + begin, t.order.begin() + mid, t.order.begin() + end,
                         [&](int64_t a, int64_t b) { return p[3 * a + axis] < p[3 * b + axis]; });
        const int64_t left = build(t, p, begin, mid);
        const int64_t right = build(t, p, mid, end);
        t.nodes[id].left = left;
        t.nodes[id].right = right;
    }
    return id;
}

inline double point_d2(const double* q, const double* p) {
    const double d0 = q[0] - p[0], d1 = q[1] - p[1], d2 = q[2] - p[2];
    return d0 * d0 + d1 * d1 + d2 * d2;
}

// Squared distance from q to the box (a lower bound of the distance to any point in it, also in
// floating point: each term is monotonic in the coordinate).
inline double box_d2(const double* q, const Node& n) {
    double s = 0.0;
    for (int a = 0; a < 3; ++a) {
        double d = 0.0;
        if (q[a] < n.lo[a]) d = n.lo[a] - q[a];
        else if (q[a] > n.hi[a]) d = q[a] - n.hi[a];
        s += d * d;
    }
    return s;
}

// The search's order on points: nearer first, and of equally near ones the lowest index (SciPy's).
// Takes (d2, idx) as the best when it comes first; true when it did.
inline bool take_if_first(double d2, int64_t idx, double& best2, int64_t& best) {
    if (d2 > best2 || (d2 == best2 && idx >= best)) return false;
    best2 = d2;
    best = idx;
    return true;
}

struct Pending {
    int64_t node;
    double d2;  // squared distance from the query to the node's box
};

// Lexicographic minimum of (d², index) over the tree's points (best: the bound so far, updated).
void search(const Tree& t, const double* q, double& best2, int64_t& best, std::vector<Pending>& stack) {
    stack.clear();
    stack.push_back({0, box_d2(q, t.nodes[0])});
    while (!stack.empty()) {
        const Pending top = stack.back();
        stack.pop_back();
        if (top.d2 > best2) continue;  // equal distances are still searched: ties go to the lowest index
        const Node& n = t.nodes[top.node];
        if (n.left < 0) {
            for (int64_t i = n.begin; i < n.end; ++i) {
                const double d2 = point_d2(q, &t.xyz[3 * i]);
                if (d2 <= best2) take_if_first(d2, t.order[i], best2, best);  // only a near one reads its index
            }
            continue;
        }
        // Nearer child last on the stack, so it is searched first; boxes beyond the bound are never pushed.
        const double dl = box_d2(q, t.nodes[n.left]), dr = box_d2(q, t.nodes[n.right]);
        const Pending left{n.left, dl}, right{n.right, dr};
        const Pending& near = dl <= dr ? left : right;
        const Pending& far = dl <= dr ? right : left;
        if (far.d2 <= best2) stack.push_back(far);
        if (near.d2 <= best2) stack.push_back(near);
    }
}

struct Candidate {
    double d;
    int64_t at;  // position in the tree's point order
};

// Every point within sqrt(r2) of q into `out` as (distance to q, tree position); false, with `out`
// incomplete, as soon as there are more than `at_most`.
bool gather(const Tree& t, const double* q, double r2, size_t at_most, std::vector<Candidate>& out,
            std::vector<Pending>& stack) {
    out.clear();
    stack.clear();
    stack.push_back({0, box_d2(q, t.nodes[0])});
    while (!stack.empty()) {
        const Pending top = stack.back();
        stack.pop_back();
        if (top.d2 > r2) continue;
        const Node& n = t.nodes[top.node];
        if (n.left < 0) {
            for (int64_t i = n.begin; i < n.end; ++i) {
                const double d2 = point_d2(q, &t.xyz[3 * i]);
                if (d2 <= r2) out.push_back({std::sqrt(d2), i});
            }
            if (out.size() > at_most) return false;
            continue;
        }
        stack.push_back({n.left, box_d2(q, t.nodes[n.left])});
        stack.push_back({n.right, box_d2(q, t.nodes[n.right])});
    }
    return true;
}

// Exact nearest points of a compact group of unbounded queries (`members`: their indices), from one
// shared candidate list instead of a tree search each. With c the centre of their box, d_c the
// distance from c to its nearest point and h the farthest query from c, each query's nearest point,
// and every point as near (ties), lies within d_c + 2h of c (triangle inequality). Candidates in
// shells of distance to c let a query stop at the first shell whose inner radius less d(c, q) exceeds
// its best: no point from there on can be as near. Distances are computed exactly as the tree search computes them (same point_d2 on the same
// coordinates), so the answers, ties to the lowest index included, are the tree search's.
// False when the candidates would be too many to pay off (a spread-out group); the caller then
// searches each query alone.
bool nearest_of_group(const Tree& t, const float* queries, const std::vector<int64_t>& members, double* distance,
                      int64_t* index, std::vector<Candidate>& candidates, std::vector<int64_t>& sorted,
                      std::vector<Pending>& stack) {
    constexpr size_t kCandidatesPerQuery = 24;  // more: a spread-out group, cheaper searched query by query
    double lo[3], hi[3];
    for (int a = 0; a < 3; ++a) lo[a] = hi[a] = (double)queries[3 * members[0] + a];
    for (int64_t i : members)
        for (int a = 0; a < 3; ++a) {
            lo[a] = std::min(lo[a], (double)queries[3 * i + a]);
            hi[a] = std::max(hi[a], (double)queries[3 * i + a]);
        }
    const double c[3] = {0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])};
    double h = 0.0;
    for (int64_t i : members) {
        const double q[3] = {(double)queries[3 * i], (double)queries[3 * i + 1], (double)queries[3 * i + 2]};
        h = std::max(h, std::sqrt(point_d2(q, c)));
    }
    double best2 = std::numeric_limits<double>::infinity();
    int64_t best = (int64_t)t.order.size();
    search(t, c, best2, best, stack);
    // widened for rounding: every distance here is exact to ~1e-15 relative
    const double reach = (std::sqrt(best2) + 2.0 * h) * (1.0 + 1e-9) + 1e-12;
    if (!gather(t, c, reach * reach, kCandidatesPerQuery * members.size(), candidates, stack)) return false;
    // Counting sort into shells of equal width around c (a full sort cost more than the scans it saves):
    // a query stops at the first shell whose inner radius is too far.
    constexpr int kShells = 16;
    const double inner = std::sqrt(best2), width = std::max((reach - inner) / kShells, 1e-300);
    int64_t starts[kShells + 1] = {};
    for (Candidate& cand : candidates) {
        const int shell = std::min(kShells - 1, std::max(0, (int)((cand.d - inner) / width)));
        cand.d = shell;  // from here on: the shell
        ++starts[shell + 1];
    }
    for (int k = 0; k < kShells; ++k) starts[k + 1] += starts[k];
    sorted.resize(candidates.size());
    int64_t fill[kShells];
    std::copy(starts, starts + kShells, fill);
    for (const Candidate& cand : candidates) sorted[fill[(int)cand.d]++] = cand.at;
    for (int64_t i : members) {
        const double q[3] = {(double)queries[3 * i], (double)queries[3 * i + 1], (double)queries[3 * i + 2]};
        const double from_c = std::sqrt(point_d2(q, c));
        double q_best2 = std::numeric_limits<double>::infinity(), q_best_d = q_best2;
        int64_t q_best = (int64_t)t.order.size();
        for (int k = 0; k < kShells; ++k) {
            // every point of shell k is at least this far from c (less a margin for rounding)
            const double shell_inner = (inner + k * width) * (1.0 - 1e-9) - 1e-12;
            if (shell_inner - from_c > q_best_d * (1.0 + 1e-9) + 1e-12) break;
            for (int64_t j = starts[k]; j < starts[k + 1]; ++j) {
                const int64_t at = sorted[j];
                const double d2 = point_d2(q, &t.xyz[3 * at]);
                if (d2 <= q_best2 && take_if_first(d2, t.order[at], q_best2, q_best)) q_best_d = std::sqrt(d2);
            }
        }
        if (q_best2 < std::numeric_limits<double>::infinity()) {
            distance[i] = std::sqrt(q_best2);
            index[i] = q_best;
        } else {  // no point at a finite distance (coordinates so large that d² overflows), as search() says
            distance[i] = std::numeric_limits<double>::infinity();
            index[i] = (int64_t)t.order.size();
        }
    }
    return true;
}

// Which cells of a uniform grid over the points hold any point (one bit per cell): a query whose
// bound box [q − r, q + r] covers only empty cells has no point within r, without a tree search.
// Most bounded queries of carving (grid samples in empty space) end here.
class OccupiedCells {
  public:
    OccupiedCells(const double* p, int64_t n, double cell) {
        for (int a = 0; a < 3; ++a) {
            lo_[a] = std::numeric_limits<double>::infinity();
            double hi = -lo_[a];
            for (int64_t i = 0; i < n; ++i) {
                lo_[a] = std::min(lo_[a], p[3 * i + a]);
                hi = std::max(hi, p[3 * i + a]);
            }
            extent_[a] = hi - lo_[a];
        }
        // Coarser cells where the points spread so far that the bits would pass 2^27 (16 MB).
        for (;; cell *= 1.25) {
            double cells = 1.0;
            for (int a = 0; a < 3; ++a) cells *= std::floor(extent_[a] / cell) + 1.0;
            if (cells <= double(int64_t(1) << 27)) break;
        }
        cell_ = cell;
        for (int a = 0; a < 3; ++a) dims_[a] = (int64_t)std::floor(extent_[a] / cell_) + 1;
        bits_.assign((dims_[0] * dims_[1] * dims_[2] + 63) / 64, 0);
        for (int64_t i = 0; i < n; ++i) {
            int64_t c[3];
            for (int a = 0; a < 3; ++a)
                c[a] = std::min(dims_[a] - 1, (int64_t)std::floor((p[3 * i + a] - lo_[a]) / cell_));
            const int64_t flat = (c[0] * dims_[1] + c[1]) * dims_[2] + c[2];
            bits_[flat >> 6] |= uint64_t(1) << (flat & 63);
        }
    }

    double cell() const { return cell_; }

    // Whether no point lies within the axis box q ± r (r at most a few cells: callers check).
    bool empty_around(const double* q, double r) const {
        int64_t c0[3], c1[3];
        for (int a = 0; a < 3; ++a) {
            const double from = (q[a] - r - lo_[a]) / cell_, to = (q[a] + r - lo_[a]) / cell_;
            if (to < 0.0 || from >= (double)dims_[a]) return true;  // the box misses every point's cell
            c0[a] = std::max<int64_t>(0, (int64_t)std::floor(from));
            c1[a] = std::min<int64_t>(dims_[a] - 1, (int64_t)std::floor(to));
        }
        for (int64_t x = c0[0]; x <= c1[0]; ++x)
            for (int64_t y = c0[1]; y <= c1[1]; ++y)
                for (int64_t z = c0[2]; z <= c1[2]; ++z) {
                    const int64_t flat = (x * dims_[1] + y) * dims_[2] + z;
                    if (bits_[flat >> 6] >> (flat & 63) & 1) return false;
                }
        return true;
    }

  private:
    double lo_[3], extent_[3], cell_;
    int64_t dims_[3];
    std::vector<uint64_t> bits_;
};

}  // namespace

void nearest_cpu(const double* points, int64_t n_points, const float* queries, int64_t n_queries,
                 const double* max_distance, int64_t n_bounds, double* distance, int64_t* index) {
    const double inf = std::numeric_limits<double>::infinity();
    if (n_points == 0) {
        std::fill(distance, distance + n_queries, inf);
        std::fill(index, index + n_queries, n_points);
        return;
    }
    Tree t;
    t.order.resize(n_points);
    std::iota(t.order.begin(), t.order.end(), 0);
    t.nodes.reserve(2 * (n_points / kLeafSize + 1) * 2);
    build(t, points, 0, n_points);
    t.xyz.resize(3 * n_points);
    for (int64_t i = 0; i < n_points; ++i)
        for (int a = 0; a < 3; ++a) t.xyz[3 * i + a] = points[3 * t.order[i] + a];

    // Occupancy grids with cells from the smallest finite bound up, doubling until the largest is
    // covered: a bounded query looks at the finest grid whose cells are at least its bound (2-3 cells
    // per axis).
    double smallest_bound = inf, largest_bound = 0.0;
    for (int64_t i = 0; i < n_bounds; ++i)
        if (std::isfinite(max_distance[i]) && max_distance[i] > 0.0) {
            smallest_bound = std::min(smallest_bound, max_distance[i]);
            largest_bound = std::max(largest_bound, max_distance[i]);
        }
    std::vector<OccupiedCells> grids;
    for (double cell = smallest_bound; largest_bound > 0.0 && grids.size() < 8; cell *= 2.0) {
        grids.emplace_back(points, n_points, cell);
        if (grids.back().cell() >= largest_bound) break;
    }
    auto nothing_within = [&](const double* q, double bound) {
        for (const OccupiedCells& g : grids)
            if (g.cell() >= bound) return g.empty_around(q, bound * (1.0 + 1e-9) + 1e-12);
        return false;
    };

    constexpr int64_t kChunk = 1024;
    constexpr int64_t kGroup = 64;       // consecutive queries whose unbounded ones are answered together
    constexpr size_t kMinGroup = 16;     // fewer unbounded ones in a group: each is searched alone
    const int64_t chunks = (n_queries + kChunk - 1) / kChunk;
#pragma omp parallel
    {
        std::vector<Pending> stack;
        stack.reserve(256);
        std::vector<Candidate> candidates;
        std::vector<int64_t> sorted;
        std::vector<int64_t> members;
        std::vector<char> answered(kGroup);
#pragma omp for schedule(dynamic, 4)
        for (int64_t c = 0; c < chunks; ++c) {
            int64_t previous = -1;
            const int64_t chunk_end = std::min(n_queries, (c + 1) * kChunk);
            for (int64_t group = c * kChunk; group < chunk_end; group += kGroup) {
                const int64_t group_end = std::min(chunk_end, group + kGroup);
                members.clear();
                for (int64_t i = group; i < group_end; ++i)
                    if (std::isinf(max_distance[n_bounds == 1 ? 0 : i]) && std::isfinite(queries[3 * i]) &&
                        std::isfinite(queries[3 * i + 1]) && std::isfinite(queries[3 * i + 2]))
                        members.push_back(i);  // a query at NaN or infinity is searched alone
                const bool together = members.size() >= kMinGroup &&
                                      nearest_of_group(t, queries, members, distance, index, candidates, sorted, stack);
                std::fill(answered.begin(), answered.end(), 0);
                if (together)
                    for (int64_t i : members) answered[i - group] = 1;
                for (int64_t i = group; i < group_end; ++i) {
                    if (answered[i - group]) continue;
                    const double q[3] = {(double)queries[3 * i], (double)queries[3 * i + 1],
                                         (double)queries[3 * i + 2]};
                    const double bound = max_distance[n_bounds == 1 ? 0 : i];
                    const double limit2 = std::isinf(bound) ? inf : bound * bound;
                    // A point within the bound (in double arithmetic) lies within the slightly widened axis box.
                    if (bound > 0.0 && std::isfinite(bound) && nothing_within(q, bound)) {
                        distance[i] = inf;
                        index[i] = n_points;
                        continue;
                    }
                    // Start from the bound: a point at exactly the bound may be taken, and is then rejected
                    // below, while anything strictly closer still replaces it.
                    double best2 = limit2;
                    int64_t best = n_points;
                    if (previous >= 0) {  // warm start: the previous answer bounds this one, when tighter
                        const double d2 = point_d2(q, &points[3 * previous]);
                        if (d2 <= best2) {
                            best2 = d2;
                            best = previous;
                        }
                    }
                    search(t, q, best2, best, stack);
                    if (best2 < limit2 && best < n_points) {
                        distance[i] = std::sqrt(best2);
                        index[i] = best;
                        previous = best;
                    } else {
                        distance[i] = inf;
                        index[i] = n_points;
                    }
                }
            }
        }
    }
}

}  // namespace carving
}  // namespace fire3d
