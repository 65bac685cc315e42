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
                if (d2 > best2) continue;
                const int64_t idx = t.order[i];
                if (d2 < best2 || idx < best) {
                    best2 = d2;
                    best = idx;
                }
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

    constexpr int64_t kChunk = 1024;
    const int64_t chunks = (n_queries + kChunk - 1) / kChunk;
#pragma omp parallel
    {
        std::vector<Pending> stack;
        stack.reserve(256);
#pragma omp for schedule(dynamic, 4)
        for (int64_t c = 0; c < chunks; ++c) {
            int64_t previous = -1;
            for (int64_t i = c * kChunk; i < std::min(n_queries, (c + 1) * kChunk); ++i) {
                const double q[3] = {(double)queries[3 * i], (double)queries[3 * i + 1], (double)queries[3 * i + 2]};
                const double bound = max_distance[n_bounds == 1 ? 0 : i];
                const double limit2 = std::isinf(bound) ? inf : bound * bound;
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

}  // namespace carving
}  // namespace fire3d
