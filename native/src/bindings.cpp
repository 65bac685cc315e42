// Python bindings (nanobind). The public, documented API is the fire3d_native Python package;
// this module takes packed arrays already validated and converted there.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>
#include <omp.h>

#include <optional>
#include <stdexcept>
#include <string>
#include <tuple>
#include <vector>

#include "baking/bake.h"
#include "carving/nearest.h"
#include "carving/visibility.h"
#include "meshing/decimate.h"
#include "meshing/surface_nets.h"
#include "stereo/plane_sweep.h"

namespace nb = nanobind;
using namespace fire3d;

namespace fire3d {
#if defined(FIRE3D_WITH_CUDA)
int cuda_device_count();
#else
int cuda_device_count() { return 0; }
#endif
}  // namespace fire3d

namespace {

template <class T>
using In = nb::ndarray<const T, nb::c_contig, nb::device::cpu>;

template <class T>
using Out = nb::ndarray<nb::numpy, T>;

template <class T>
Out<T> to_numpy(std::vector<T>&& data, std::initializer_list<size_t> shape) {
    auto* heap = new std::vector<T>(std::move(data));
    nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
    return Out<T>(heap->data(), shape, owner);
}

bool use_cuda(const std::string& device) {
    if (device == "cpu") return false;
    if (device != "cuda") throw std::invalid_argument("device must be 'cpu' or 'cuda', got '" + device + "'");
#if defined(FIRE3D_WITH_CUDA)
    if (cuda_device_count() == 0) throw std::runtime_error("device='cuda' but no CUDA device is visible");
    return true;
#else
    throw std::runtime_error("device='cuda' but fire3d_native was built without CUDA (no nvcc at build time)");
#endif
}

void check_offsets(const In<int64_t>& offsets, int64_t count, int64_t total, const char* what) {
    if ((int64_t)offsets.shape(0) != count + 1) throw std::invalid_argument(std::string(what) + ": offsets must have B + 1 entries");
    const int64_t* o = offsets.data();
    if (o[0] != 0 || o[count] != total) throw std::invalid_argument(std::string(what) + ": offsets must start at 0 and end at the total");
    for (int64_t b = 0; b < count; ++b)
        if (o[b + 1] < o[b]) throw std::invalid_argument(std::string(what) + ": offsets must not decrease");
}

std::tuple<Out<float>, Out<int32_t>, Out<int64_t>, Out<int64_t>> surface_nets(
    In<float> values, In<int64_t> offsets, In<int32_t> dims, In<float> origin, In<float> voxel_size, const std::string& device,
    Progress* progress) {
    const int64_t B = (int64_t)voxel_size.shape(0);
    check_offsets(offsets, B, (int64_t)values.size(), "surface_nets");
    if ((int64_t)dims.size() != 3 * B || (int64_t)origin.size() != 3 * B) throw std::invalid_argument("surface_nets: dims and origin must be (B, 3)");
    for (int64_t b = 0; b < B; ++b) {
        const int32_t* d = dims.data() + 3 * b;
        if (d[0] < 1 || d[1] < 1 || d[2] < 1 || (int64_t)d[0] * d[1] * d[2] != offsets.data()[b + 1] - offsets.data()[b])
            throw std::invalid_argument("surface_nets: object " + std::to_string(b) + " has dims that do not match its sample count");
    }
    bool cuda = use_cuda(device);
    meshing::GridBatch grids{values.data(), offsets.data(), dims.data(), origin.data(), voxel_size.data(), B};
    if (progress) progress->reset(B);
    meshing::MeshResult r;
    {
        nb::gil_scoped_release release;
#if defined(FIRE3D_WITH_CUDA)
        r = cuda ? meshing::surface_nets_cuda(grids, progress) : meshing::surface_nets_cpu(grids, progress);
#else
        (void)cuda;
        r = meshing::surface_nets_cpu(grids, progress);
#endif
    }
    size_t nv = r.vertices.size() / 3, nf = r.faces.size() / 3;
    return {to_numpy(std::move(r.vertices), {nv, 3}), to_numpy(std::move(r.faces), {nf, 3}),
            to_numpy(std::move(r.vertex_offsets), {(size_t)B + 1}), to_numpy(std::move(r.face_offsets), {(size_t)B + 1})};
}

std::tuple<Out<uint8_t>, Out<uint8_t>, Out<uint8_t>, Out<int64_t>> bake(
    In<float> vertices, In<float> normals, In<float> uvs, In<float> attrs, In<int32_t> faces, In<int64_t> vertex_offsets,
    In<int64_t> face_offsets, In<float> poses, In<int32_t> texture_size, const std::vector<In<uint8_t>>& rgb,
    const std::vector<In<float>>& depth, In<float> K,
    In<float> T_world_cam, float depth_tol_abs, float depth_tol_rel, float angle_power, float min_cos, int padding_iterations, int max_views,
    const std::string& device, Progress* progress) {
    const int64_t B = (int64_t)texture_size.shape(0);
    const int64_t V = (int64_t)vertices.size() / 3;
    check_offsets(vertex_offsets, B, V, "bake: vertex_offsets");
    check_offsets(face_offsets, B, (int64_t)faces.size() / 3, "bake: face_offsets");
    if ((int64_t)normals.size() != 3 * V || (int64_t)uvs.size() != 2 * V || (int64_t)attrs.size() != 5 * V)
        throw std::invalid_argument("bake: normals (V, 3), uvs (V, 2) and attributes (V, 5) must match the vertices");
    if ((int64_t)poses.size() != 16 * B) throw std::invalid_argument("bake: poses must be (B, 4, 4)");
    for (int64_t b = 0; b < B; ++b) {
        if (texture_size.data()[b] < 1) throw std::invalid_argument("bake: texture sizes must be positive");
        const int64_t nv = vertex_offsets.data()[b + 1] - vertex_offsets.data()[b];
        for (int64_t i = 3 * face_offsets.data()[b]; i < 3 * face_offsets.data()[b + 1]; ++i)
            if (faces.data()[i] < 0 || faces.data()[i] >= nv)
                throw std::invalid_argument("bake: object " + std::to_string(b) + " has a face index outside its vertices");
    }
    // Each frame's images are read where they are: no packed (N, H, W) copy of the capture.
    const int64_t N = (int64_t)rgb.size();
    if ((int64_t)depth.size() != N) throw std::invalid_argument("bake: one depth image per colour image");
    if (N && rgb[0].ndim() != 3) throw std::invalid_argument("bake: every frame must be rgb (H, W, 3) and depth (H, W) of one size");
    const size_t H = N ? rgb[0].shape(0) : 0, W = N ? rgb[0].shape(1) : 0;
    std::vector<const uint8_t*> rgb_at(N);
    std::vector<const float*> depth_at(N);
    for (int64_t n = 0; n < N; ++n) {
        if (rgb[n].ndim() != 3 || rgb[n].shape(0) != H || rgb[n].shape(1) != W || rgb[n].shape(2) != 3 || depth[n].ndim() != 2 ||
            depth[n].shape(0) != H || depth[n].shape(1) != W)
            throw std::invalid_argument("bake: every frame must be rgb (H, W, 3) and depth (H, W) of one size");
        rgb_at[n] = rgb[n].data();
        depth_at[n] = depth[n].data();
    }
    if ((int64_t)K.size() != 9 * N || (int64_t)T_world_cam.size() != 16 * N) throw std::invalid_argument("bake: K (N, 3, 3) and T_world_cam (N, 4, 4)");
    bool cuda = use_cuda(device);
    baking::MeshBatch m{vertices.data(), normals.data(), uvs.data(), attrs.data(), faces.data(), vertex_offsets.data(),
                        face_offsets.data(), poses.data(), texture_size.data(), B};
    baking::FrameBatch f{rgb_at.data(), depth_at.data(), K.data(), T_world_cam.data(), N, (int)H, (int)W};
    baking::BakeParams prm;
    prm.depth_tol_abs = depth_tol_abs;
    prm.depth_tol_rel = depth_tol_rel;
    prm.angle_power = angle_power;
    prm.min_cos = min_cos;
    prm.padding_iterations = padding_iterations;
    prm.max_views = max_views;
    if (progress) progress->reset(B);
    baking::BakeResult r;
    {
        nb::gil_scoped_release release;
#if defined(FIRE3D_WITH_CUDA)
        r = cuda ? baking::bake_cuda(m, f, prm, progress) : baking::bake_cpu(m, f, prm, progress);
#else
        (void)cuda;
        r = baking::bake_cpu(m, f, prm, progress);
#endif
    }
    size_t n = r.source.size();
    return {to_numpy(std::move(r.base_colour), {n, 3}), to_numpy(std::move(r.metallic_roughness), {n, 3}),
            to_numpy(std::move(r.source), {n}), to_numpy(std::move(r.texel_offsets), {(size_t)B + 1})};
}

// ---- decimation (CPU only) ----------------------------------------------------------------------

std::tuple<Out<float>, Out<int32_t>, Out<int64_t>, Out<int64_t>> decimate(
    In<float> vertices, In<int32_t> faces, In<int64_t> vertex_offsets, In<int64_t> face_offsets, In<int64_t> max_faces,
    double min_normal_cos, Progress* progress) {
    const int64_t B = (int64_t)max_faces.shape(0);
    check_offsets(vertex_offsets, B, (int64_t)vertices.size() / 3, "decimate: vertex_offsets");
    check_offsets(face_offsets, B, (int64_t)faces.size() / 3, "decimate: face_offsets");
    for (int64_t b = 0; b < B; ++b) {
        const int64_t nv = vertex_offsets.data()[b + 1] - vertex_offsets.data()[b];
        for (int64_t i = 3 * face_offsets.data()[b]; i < 3 * face_offsets.data()[b + 1]; ++i)
            if (faces.data()[i] < 0 || faces.data()[i] >= nv)
                throw std::invalid_argument("decimate: object " + std::to_string(b) + " has a face index outside its vertices");
    }
    meshing::DecimateBatch batch{vertices.data(), faces.data(), vertex_offsets.data(), face_offsets.data(), max_faces.data(), B};
    meshing::DecimateParams params;
    params.min_normal_cos = min_normal_cos;
    if (progress) progress->reset(B);
    meshing::DecimateResult r;
    {
        nb::gil_scoped_release release;
        r = meshing::decimate_cpu(batch, params, progress);
    }
    size_t nv = r.vertices.size() / 3, nf = r.faces.size() / 3;
    return {to_numpy(std::move(r.vertices), {nv, 3}), to_numpy(std::move(r.faces), {nf, 3}),
            to_numpy(std::move(r.vertex_offsets), {(size_t)B + 1}), to_numpy(std::move(r.face_offsets), {(size_t)B + 1})};
}

// ---- carving: visibility counts (CPU only) --------------------------------------------------------

std::tuple<Out<int32_t>, Out<int32_t>, Out<int32_t>> count_visibility(In<float> points, std::optional<In<float>> normals,
                                                                       In<float> depth, In<int64_t> depth_offsets, In<int32_t> sizes,
                                                                       In<float> projection, In<double> centres, float base, float per_m,
                                                                       float per_m2, double min_facing_cos) {
    if (points.ndim() != 2 || points.shape(1) != 3) throw std::invalid_argument("count_visibility: points must be (M, 3)");
    if (normals && normals->size() != points.size()) throw std::invalid_argument("count_visibility: normals must be (M, 3) like the points");
    const int64_t N = (int64_t)sizes.size() / 2;
    if ((int64_t)sizes.size() != 2 * N || (int64_t)projection.size() != 12 * N)
        throw std::invalid_argument("count_visibility: sizes must be (N, 2) and projection (N, 3, 4)");
    if (normals && (int64_t)centres.size() != 3 * N) throw std::invalid_argument("count_visibility: centres must be (N, 3)");
    check_offsets(depth_offsets, N, (int64_t)depth.size(), "count_visibility: depth_offsets");
    for (int64_t f = 0; f < N; ++f)
        if ((int64_t)sizes.data()[2 * f] * sizes.data()[2 * f + 1] != depth_offsets.data()[f + 1] - depth_offsets.data()[f])
            throw std::invalid_argument("count_visibility: frame " + std::to_string(f) + " has a size that does not match its depth image");
    const int64_t M = (int64_t)points.shape(0);
    std::vector<int32_t> free(M), surface(M), occluded(M);
    carving::DepthFrames frames{depth.data(), depth_offsets.data(), sizes.data(), projection.data(), centres.data(), N};
    const float* normals_data = normals ? normals->data() : nullptr;
    {
        nb::gil_scoped_release release;
        carving::count_visibility_cpu(points.data(), normals_data, min_facing_cos, M, frames, carving::Margin{base, per_m, per_m2},
                                      free.data(), surface.data(), occluded.data());
    }
    return {to_numpy(std::move(free), {(size_t)M}), to_numpy(std::move(surface), {(size_t)M}),
            to_numpy(std::move(occluded), {(size_t)M})};
}

std::tuple<Out<double>, Out<int64_t>> nearest(In<double> points, In<float> queries, In<double> max_distance) {
    if (points.ndim() != 2 || points.shape(1) != 3 || queries.ndim() != 2 || queries.shape(1) != 3)
        throw std::invalid_argument("nearest: points and queries must be (N, 3) and (M, 3)");
    const int64_t N = (int64_t)points.shape(0), M = (int64_t)queries.shape(0);
    const int64_t n_bounds = (int64_t)max_distance.size();
    if (max_distance.ndim() != 1 || (n_bounds != 1 && n_bounds != M))
        throw std::invalid_argument("nearest: max_distance must hold one value or one per query");
    for (int64_t i = 0; i < n_bounds; ++i)
        if (!(max_distance.data()[i] >= 0.0)) throw std::invalid_argument("nearest: max_distance must be non-negative");
    std::vector<double> distance(M);
    std::vector<int64_t> index(M);
    {
        nb::gil_scoped_release release;
        carving::nearest_cpu(points.data(), N, queries.data(), M, max_distance.data(), n_bounds, distance.data(),
                             index.data());
    }
    return {to_numpy(std::move(distance), {(size_t)M}), to_numpy(std::move(index), {(size_t)M})};
}

// ---- stereo: plane-sweep matching cost -------------------------------------------------------------

Out<float> plane_sweep(In<float> reference, In<float> sources, In<double> homographies, int window, int keep) {
    if (reference.ndim() != 2 || sources.ndim() != 3 || sources.shape(1) != reference.shape(0) ||
        sources.shape(2) != reference.shape(1))
        throw std::invalid_argument("plane_sweep: reference must be (H, W) and sources (S, H, W)");
    const int64_t S = (int64_t)sources.shape(0);
    if (S < 1 || homographies.ndim() != 4 || (int64_t)homographies.shape(0) != S || homographies.shape(2) != 3 ||
        homographies.shape(3) != 3)
        throw std::invalid_argument("plane_sweep: homographies must be (S, D, 3, 3) with S >= 1");
    if (window < 1 || window % 2 == 0) throw std::invalid_argument("plane_sweep: window must be odd and positive");
    stereo::SweepImages images{reference.data(), sources.data(), homographies.data(), (int)reference.shape(0),
                               (int)reference.shape(1), (int)S, (int)homographies.shape(1)};
    stereo::SweepParams prm;
    prm.window = window;
    prm.keep = keep;
    std::vector<float> cost;
    {
        nb::gil_scoped_release release;
        cost = stereo::plane_sweep_cpu(images, prm);
    }
    return to_numpy(std::move(cost), {(size_t)images.n_planes, (size_t)images.height, (size_t)images.width});
}

}  // namespace

NB_MODULE(_core, mod) {
    mod.doc() = "FIRE3D native kernels (use the fire3d_native package, not this module)";

    nb::class_<Progress>(mod, "Progress", "Progress counter of one call: objects done / total, readable while it runs")
        .def(nb::init<>())
        .def_prop_ro("done", [](const Progress& p) { return p.done.load(); })
        .def_prop_ro("total", [](const Progress& p) { return p.total.load(); });

    mod.def("built_with_cuda", []() {
#if defined(FIRE3D_WITH_CUDA)
        return true;
#else
        return false;
#endif
    });
    mod.def("cuda_device_count", []() { return fire3d::cuda_device_count(); });
    mod.def("set_num_threads", [](int n) { omp_set_num_threads(n); });
    mod.def("get_num_threads", []() { return omp_get_max_threads(); });

    mod.def("surface_nets", &surface_nets, nb::arg("values"), nb::arg("offsets"), nb::arg("dims"), nb::arg("origin"),
            nb::arg("voxel_size"), nb::arg("device"), nb::arg("progress").none());
    mod.def("bake", &bake, nb::arg("vertices"), nb::arg("normals"), nb::arg("uvs"), nb::arg("attributes"), nb::arg("faces"),
            nb::arg("vertex_offsets"), nb::arg("face_offsets"), nb::arg("poses"), nb::arg("texture_size"), nb::arg("rgb"),
            nb::arg("depth"), nb::arg("K"), nb::arg("T_world_cam"), nb::arg("depth_tol_abs"), nb::arg("depth_tol_rel"),
            nb::arg("angle_power"), nb::arg("min_cos"), nb::arg("padding_iterations"), nb::arg("max_views"), nb::arg("device"),
            nb::arg("progress").none());
    mod.def("decimate", &decimate, nb::arg("vertices"), nb::arg("faces"), nb::arg("vertex_offsets"), nb::arg("face_offsets"),
            nb::arg("max_faces"), nb::arg("min_normal_cos"), nb::arg("progress").none());
    mod.def("count_visibility", &count_visibility, nb::arg("points"), nb::arg("normals").none(), nb::arg("depth"),
            nb::arg("depth_offsets"), nb::arg("sizes"), nb::arg("projection"), nb::arg("centres"), nb::arg("base"),
            nb::arg("per_m"), nb::arg("per_m2"), nb::arg("min_facing_cos"));
    mod.def("nearest", &nearest, nb::arg("points"), nb::arg("queries"), nb::arg("max_distance"));
    mod.def("plane_sweep", &plane_sweep, nb::arg("reference"), nb::arg("sources"), nb::arg("homographies"),
            nb::arg("window"), nb::arg("keep"));
}
