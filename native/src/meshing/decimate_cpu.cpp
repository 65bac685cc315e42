// CPU quadric decimation (see decimate.h): a lazy min-heap of edge collapses per object, objects in parallel.
#include <omp.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

#include "meshing/decimate.h"

namespace fire3d {
namespace meshing {
namespace {

using Vec3 = std::array<double, 3>;
using Quadric = std::array<double, 10>;  // symmetric 4×4: a², ab, ac, ad, b², bc, bd, c², cd, d²

inline Vec3 sub(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
inline Vec3 cross(const Vec3& a, const Vec3& b) {
    return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
inline double dot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

double error(const Quadric& q, const Vec3& p) {
    const double x = p[0], y = p[1], z = p[2];
    return q[0] * x * x + 2 * q[1] * x * y + 2 * q[2] * x * z + 2 * q[3] * x + q[4] * y * y + 2 * q[5] * y * z +
           2 * q[6] * y + q[7] * z * z + 2 * q[8] * z + q[9];
}

// The point minimising q, when the 3×3 system is well conditioned.
bool optimum(const Quadric& q, Vec3& p) {
    const double a = q[0], b = q[1], c = q[2], d = q[4], e = q[5], f = q[7];
    const double c00 = d * f - e * e, c01 = c * e - b * f, c02 = b * e - c * d;
    const double det = a * c00 + b * c01 + c * c02;
    const double scale = std::max({std::fabs(a), std::fabs(b), std::fabs(c), std::fabs(d), std::fabs(e), std::fabs(f)});
    if (!(std::fabs(det) > 1e-9 * scale * scale * scale)) return false;
    const double c11 = a * f - c * c, c12 = b * c - a * e, c22 = a * d - b * b;
    const double r0 = -q[3], r1 = -q[6], r2 = -q[8];
    p = {(c00 * r0 + c01 * r1 + c02 * r2) / det, (c01 * r0 + c11 * r1 + c12 * r2) / det,
         (c02 * r0 + c12 * r1 + c22 * r2) / det};
    return std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]);
}

struct Candidate {
    double cost;
    int32_t a, b;
    uint32_t version_a, version_b;
    Vec3 target;
};

// Min-heap of candidates by (cost, a, b), 4-ary over small keys (the candidates themselves stay
// where they were pushed): most of decimation's time went to the binary heap's sift-downs.
// At most one candidate per edge is current (its endpoints' versions), so any heap pops the
// current ones in the same order: results do not depend on how ties among stale ones fall.
class CandidateHeap {
  public:
    void push(const Candidate& c) {
        const uint32_t slot = (uint32_t)store_.size();
        store_.push_back(c);
        keys_.push_back({c.cost, c.a, c.b, slot});
        size_t i = keys_.size() - 1;
        const Key k = keys_[i];
        while (i > 0) {
            const size_t parent = (i - 1) / 4;
            if (!less(k, keys_[parent])) break;
            keys_[i] = keys_[parent];
            i = parent;
        }
        keys_[i] = k;
    }
    bool empty() const { return keys_.empty(); }
    const Candidate& top() const { return store_[keys_[0].slot]; }
    void pop() {
        const Key last = keys_.back();
        keys_.pop_back();
        if (keys_.empty()) return;
        size_t i = 0;
        const size_t n = keys_.size();
        for (;;) {
            const size_t first = 4 * i + 1;
            if (first >= n) break;
            size_t best = first;
            for (size_t c = first + 1; c < std::min(first + 4, n); ++c)
                if (less(keys_[c], keys_[best])) best = c;
            if (!less(keys_[best], last)) break;
            keys_[i] = keys_[best];
            i = best;
        }
        keys_[i] = last;
    }
    void clear() {
        keys_.clear();
        store_.clear();
    }

  private:
    struct Key {
        double cost;
        int32_t a, b;
        uint32_t slot;
    };
    static bool less(const Key& x, const Key& y) {
        if (x.cost != y.cost) return x.cost < y.cost;
        if (x.a != y.a) return x.a < y.a;
        return x.b < y.b;
    }
    std::vector<Key> keys_;
    std::vector<Candidate> store_;
};

class Decimator {
public:
    Decimator(const float* vertices, int64_t nv, const int32_t* faces, int64_t nf, const DecimateParams& params)
        : prm_(params), pos_(nv), quadric_(nv, Quadric{}), faces_(nf), face_alive_(nf, 1), vertex_faces_(nv),
          version_(nv, 0), alive_faces_(nf) {
        for (int64_t v = 0; v < nv; ++v) pos_[v] = {vertices[3 * v], vertices[3 * v + 1], vertices[3 * v + 2]};
        for (int64_t f = 0; f < nf; ++f) {
            faces_[f] = {faces[3 * f], faces[3 * f + 1], faces[3 * f + 2]};
            for (int k = 0; k < 3; ++k) vertex_faces_[faces_[f][k]].push_back((int32_t)f);
            Vec3 n = cross(sub(pos_[faces_[f][1]], pos_[faces_[f][0]]), sub(pos_[faces_[f][2]], pos_[faces_[f][0]]));
            const double len = std::sqrt(dot(n, n));
            if (len == 0) continue;
            const double area = 0.5 * len;
            n = {n[0] / len, n[1] / len, n[2] / len};
            const double d = -dot(n, pos_[faces_[f][0]]);
            const double plane[4] = {n[0], n[1], n[2], d};
            int i = 0;
            for (int r = 0; r < 4; ++r)
                for (int c = r; c < 4; ++c) {
                    const double w = area * plane[r] * plane[c];
                    for (int k = 0; k < 3; ++k) quadric_[faces_[f][k]][i] += w;
                    ++i;
                }
        }
    }

    void run(int64_t max_faces) {
        // Rejected collapses are only retried when an endpoint changes; a fresh pass over all edges
        // catches those whose surroundings changed, until a pass collapses nothing.
        while (alive_faces_ > max_faces) {
            push_all_edges();
            const int64_t before = alive_faces_;
            while (!heap_.empty() && alive_faces_ > max_faces) {
                const Candidate c = heap_.top();
                heap_.pop();
                if (version_[c.a] != c.version_a || version_[c.b] != c.version_b) continue;
                collapse(c);
            }
            heap_.clear();
            if (alive_faces_ == before) break;
        }
    }

    void write(std::vector<float>& vertices, std::vector<int32_t>& faces) const {
        std::vector<int32_t> index(pos_.size(), -1);
        for (size_t f = 0; f < faces_.size(); ++f)
            if (face_alive_[f])
                for (int k = 0; k < 3; ++k) index[faces_[f][k]] = 0;
        int32_t next = 0;
        for (size_t v = 0; v < pos_.size(); ++v)
            if (index[v] == 0) {
                index[v] = next++;
                for (int k = 0; k < 3; ++k) vertices.push_back((float)pos_[v][k]);
            }
        for (size_t f = 0; f < faces_.size(); ++f)
            if (face_alive_[f])
                for (int k = 0; k < 3; ++k) faces.push_back(index[faces_[f][k]]);
    }

private:
    void push_edge(int32_t a, int32_t b) {
        if (a > b) std::swap(a, b);
        Quadric q;
        for (int i = 0; i < 10; ++i) q[i] = quadric_[a][i] + quadric_[b][i];
        const Vec3 mid = {(pos_[a][0] + pos_[b][0]) / 2, (pos_[a][1] + pos_[b][1]) / 2, (pos_[a][2] + pos_[b][2]) / 2};
        const Vec3 ab = sub(pos_[b], pos_[a]);
        Vec3 best;
        double cost;
        Vec3 p;
        // the optimum, unless it lies implausibly far from the edge (a nearly flat neighbourhood)
        if (optimum(q, p) && dot(sub(p, mid), sub(p, mid)) <= dot(ab, ab)) {
            best = p;
            cost = error(q, p);
        } else {
            best = pos_[a];
            cost = error(q, pos_[a]);
            for (const Vec3& o : {pos_[b], mid}) {
                const double e = error(q, o);
                if (e < cost) cost = e, best = o;
            }
        }
        // Flat regions have (nearly) zero error everywhere: a small length term makes them collapse
        // shortest edges first, evenly, instead of by vertex index into fans. The quadric's trace is the
        // area it covers, so the term reads as an error of 1% of the edge length over that area.
        const double area = q[0] + q[4] + q[7];
        cost = std::max(cost, 0.0) + 1e-4 * area * dot(ab, ab);
        heap_.push({cost, a, b, version_[a], version_[b], best});
    }

    void push_all_edges() {
        for (size_t f = 0; f < faces_.size(); ++f) {
            if (!face_alive_[f]) continue;
            for (int k = 0; k < 3; ++k) {
                const int32_t a = faces_[f][k], b = faces_[f][(k + 1) % 3];
                if (a < b) push_edge(a, b);  // each edge of a closed mesh once (its other face has b -> a)
            }
        }
    }

    void alive_faces_of(int32_t v, std::vector<int32_t>& out) const {
        out.clear();
        for (int32_t f : vertex_faces_[v])
            if (face_alive_[f]) out.push_back(f);
    }

    static bool has(const std::array<int32_t, 3>& face, int32_t v) { return face[0] == v || face[1] == v || face[2] == v; }

    void neighbours(const std::vector<int32_t>& faces, int32_t v, std::vector<int32_t>& out) const {
        out.clear();
        for (int32_t f : faces)
            for (int k = 0; k < 3; ++k)
                if (faces_[f][k] != v) out.push_back(faces_[f][k]);
        std::sort(out.begin(), out.end());
        out.erase(std::unique(out.begin(), out.end()), out.end());
    }

    // Sorted edges (as one key each) opposite v in v's faces that do not contain `other`.
    void link_edges(const std::vector<int32_t>& faces, int32_t v, int32_t other, std::vector<int64_t>& out) const {
        out.clear();
        for (int32_t f : faces) {
            if (has(faces_[f], other)) continue;
            int32_t e[2], n = 0;
            for (int k = 0; k < 3; ++k)
                if (faces_[f][k] != v) e[n++] = faces_[f][k];
            out.push_back((int64_t)std::min(e[0], e[1]) << 32 | (int64_t)std::max(e[0], e[1]));
        }
        std::sort(out.begin(), out.end());
    }

    // Whether moving vertex `moved` of face f to p keeps the face from folding over or degenerating.
    bool keeps_orientation(int32_t f, int32_t moved, const Vec3& p) const {
        Vec3 c[3], d[3];
        for (int k = 0; k < 3; ++k) {
            c[k] = pos_[faces_[f][k]];
            d[k] = faces_[f][k] == moved ? p : c[k];
        }
        const Vec3 n_old = cross(sub(c[1], c[0]), sub(c[2], c[0]));
        const Vec3 n_new = cross(sub(d[1], d[0]), sub(d[2], d[0]));
        const double l_old = std::sqrt(dot(n_old, n_old)), l_new = std::sqrt(dot(n_new, n_new));
        if (!(l_new > 1e-3 * l_old)) return false;
        return dot(n_old, n_new) >= prm_.min_normal_cos * l_old * l_new;
    }

    void collapse(const Candidate& c) {
        const int32_t a = c.a, b = c.b;
        alive_faces_of(a, faces_a_);
        alive_faces_of(b, faces_b_);
        int shared = 0;
        for (int32_t f : faces_a_) shared += has(faces_[f], b);
        if (shared != 2 || alive_faces_ - 2 < 4) return;
        // link condition: the endpoints' only common neighbours are the two faces' third vertices
        neighbours(faces_a_, a, ring_a_);
        neighbours(faces_b_, b, ring_b_);
        int common = 0;
        for (size_t i = 0, j = 0; i < ring_a_.size() && j < ring_b_.size();) {
            if (ring_a_[i] < ring_b_[j]) ++i;
            else if (ring_b_[j] < ring_a_[i]) ++j;
            else ++common, ++i, ++j;
        }
        if (common != 2) return;
        // ... and their links share no edge (else the collapse folds a tetrahedral cap into twin faces)
        link_edges(faces_a_, a, b, edges_a_);
        link_edges(faces_b_, b, a, edges_b_);
        for (size_t i = 0, j = 0; i < edges_a_.size() && j < edges_b_.size();) {
            if (edges_a_[i] < edges_b_[j]) ++i;
            else if (edges_b_[j] < edges_a_[i]) ++j;
            else return;
        }
        for (int32_t f : faces_a_)
            if (!has(faces_[f], b) && !keeps_orientation(f, a, c.target)) return;
        for (int32_t f : faces_b_)
            if (!has(faces_[f], a) && !keeps_orientation(f, b, c.target)) return;

        std::vector<int32_t>& merged = merged_;
        merged.clear();
        for (int32_t f : faces_a_) {
            if (has(faces_[f], b)) {
                face_alive_[f] = 0;
                --alive_faces_;
            } else {
                merged.push_back(f);
            }
        }
        for (int32_t f : faces_b_) {
            if (!face_alive_[f]) continue;
            for (int k = 0; k < 3; ++k)
                if (faces_[f][k] == b) faces_[f][k] = a;
            merged.push_back(f);
        }
        std::sort(merged.begin(), merged.end());
        vertex_faces_[a].assign(merged.begin(), merged.end());
        vertex_faces_[b].clear();
        pos_[a] = c.target;
        for (int i = 0; i < 10; ++i) quadric_[a][i] += quadric_[b][i];
        ++version_[a];
        ++version_[b];
        neighbours(vertex_faces_[a], a, ring_a_);
        for (int32_t n : ring_a_) push_edge(a, n);
    }

    const DecimateParams& prm_;
    std::vector<Vec3> pos_;
    std::vector<Quadric> quadric_;
    std::vector<std::array<int32_t, 3>> faces_;
    std::vector<char> face_alive_;
    std::vector<std::vector<int32_t>> vertex_faces_;
    std::vector<uint32_t> version_;
    int64_t alive_faces_;
    CandidateHeap heap_;
    std::vector<int32_t> faces_a_, faces_b_, ring_a_, ring_b_, merged_;  // scratch
    std::vector<int64_t> edges_a_, edges_b_;
};

}  // namespace

DecimateResult decimate_cpu(const DecimateBatch& m, const DecimateParams& params, Progress* progress) {
    std::vector<std::vector<float>> vertices(m.count);
    std::vector<std::vector<int32_t>> faces(m.count);
    const std::vector<int64_t> order =
        largest_first(m.count, [&](int64_t b) { return m.face_offsets[b + 1] - m.face_offsets[b]; });
#pragma omp parallel for schedule(dynamic, 1)
    for (int64_t k = 0; k < m.count; ++k) {
        const int64_t b = order[k];
        const int64_t v0 = m.vertex_offsets[b], f0 = m.face_offsets[b];
        Decimator d(m.vertices + 3 * v0, m.vertex_offsets[b + 1] - v0, m.faces + 3 * f0, m.face_offsets[b + 1] - f0, params);
        d.run(m.max_faces[b]);
        d.write(vertices[b], faces[b]);
        if (progress) progress->step();
    }
    DecimateResult r;
    r.vertex_offsets.assign(m.count + 1, 0);
    r.face_offsets.assign(m.count + 1, 0);
    for (int64_t b = 0; b < m.count; ++b) {
        r.vertex_offsets[b + 1] = r.vertex_offsets[b] + (int64_t)vertices[b].size() / 3;
        r.face_offsets[b + 1] = r.face_offsets[b] + (int64_t)faces[b].size() / 3;
        r.vertices.insert(r.vertices.end(), vertices[b].begin(), vertices[b].end());
        r.faces.insert(r.faces.end(), faces[b].begin(), faces[b].end());
    }
    return r;
}

}  // namespace meshing
}  // namespace fire3d
