// Times pcl::IntegralImageNormalEstimation (AVERAGE_3D_GRADIENT, border policy ignore) on one organized
// cloud and writes its normals, for benchmarks/bench_normals.py.
//
// Usage: normals_harness IN OUT MAX_DEPTH_CHANGE_FACTOR NORMAL_SMOOTHING_SIZE DEPTH_DEPENDENT RUNS
//                        [U0 V0 U1 V1]
// IN:  int32 height, int32 width, then height*width*3 float32 camera-frame points (metres, NaN = no reading).
// OUT: height*width*3 float32 normals (NaN where undefined or outside the ROI).
// With a ROI (half-open pixel box) the estimator gets the ROI's point indices (computeFeaturePart).
// Prints the wall time in milliseconds of each run, one per line; only setInputCloud + compute are timed.
#include <pcl/features/integral_image_normal.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <vector>

int main(int argc, char** argv) {
  if (argc != 7 && argc != 11) {
    std::fprintf(stderr, "usage: %s IN OUT FACTOR SMOOTHING DEPTH_DEPENDENT RUNS [U0 V0 U1 V1]\n", argv[0]);
    return 2;
  }
  const float factor = std::strtof(argv[3], nullptr);
  const float smoothing = std::strtof(argv[4], nullptr);
  const bool depth_dependent = std::atoi(argv[5]) != 0;
  const int runs = std::max(1, std::atoi(argv[6]));

  std::FILE* in = std::fopen(argv[1], "rb");
  if (!in) { std::perror(argv[1]); return 1; }
  std::int32_t dims[2];
  if (std::fread(dims, sizeof(std::int32_t), 2, in) != 2) { std::fprintf(stderr, "short header\n"); return 1; }
  const std::size_t height = dims[0], width = dims[1], n = height * width;
  std::vector<float> xyz(n * 3);
  if (std::fread(xyz.data(), sizeof(float), xyz.size(), in) != xyz.size()) {
    std::fprintf(stderr, "short data\n");
    return 1;
  }
  std::fclose(in);

  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>(width, height));
  for (std::size_t i = 0; i < n; ++i) {
    (*cloud)[i].x = xyz[3 * i];
    (*cloud)[i].y = xyz[3 * i + 1];
    (*cloud)[i].z = xyz[3 * i + 2];
  }
  cloud->is_dense = false;

  pcl::IndicesPtr indices;
  if (argc == 11) {
    const int u0 = std::atoi(argv[7]), v0 = std::atoi(argv[8]), u1 = std::atoi(argv[9]), v1 = std::atoi(argv[10]);
    indices.reset(new pcl::Indices);
    for (int v = v0; v < v1; ++v)
      for (int u = u0; u < u1; ++u) indices->push_back(v * static_cast<int>(width) + u);
  }

  pcl::IntegralImageNormalEstimation<pcl::PointXYZ, pcl::Normal> ne;
  ne.setNormalEstimationMethod(ne.AVERAGE_3D_GRADIENT);
  ne.setBorderPolicy(ne.BORDER_POLICY_IGNORE);
  ne.setMaxDepthChangeFactor(factor);
  ne.setNormalSmoothingSize(smoothing);
  ne.setDepthDependentSmoothing(depth_dependent);

  pcl::PointCloud<pcl::Normal> normals;
  std::vector<double> times_ms;
  for (int r = 0; r < runs; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    ne.setInputCloud(cloud);
    if (indices) ne.setIndices(indices);
    ne.compute(normals);
    const auto t1 = std::chrono::steady_clock::now();
    times_ms.push_back(std::chrono::duration<double, std::milli>(t1 - t0).count());
  }

  std::vector<float> out(n * 3, std::numeric_limits<float>::quiet_NaN());
  for (std::size_t k = 0; k < normals.size(); ++k) {
    const std::size_t i = indices ? static_cast<std::size_t>((*indices)[k]) : k;
    out[3 * i] = normals[k].normal_x;
    out[3 * i + 1] = normals[k].normal_y;
    out[3 * i + 2] = normals[k].normal_z;
  }
  std::FILE* o = std::fopen(argv[2], "wb");
  if (!o) { std::perror(argv[2]); return 1; }
  std::fwrite(out.data(), sizeof(float), out.size(), o);
  std::fclose(o);

  for (const double t : times_ms) std::printf("%.4f\n", t);
  return 0;
}
