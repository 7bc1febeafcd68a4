// PCL 1.13's tabletop segmentation on one organized cloud, timed, for benchmarks/bench_segmentation.py.
//
// Objects (as PCL's organized_segmentation_demo): IntegralImageNormalEstimation (COVARIANCE_MATRIX),
// OrganizedMultiPlaneSegmentation::segmentAndRefine for the planes, then
// OrganizedConnectedComponentSegmentation with a EuclideanClusterComparator that excludes the plane labels;
// clusters of at least MIN_OBJECT points are objects.
// Parts (as PCL's LCCP example): SupervoxelClustering on the object points, then LCCPSegmentation.
//
// Usage: segmentation_harness IN OUT RUNS MIN_OBJECT
// IN:  int32 height, int32 width, then height*width*3 float32 camera-frame points (metres, NaN = no reading).
// OUT: height*width int32 object ids (0 = none), then height*width int32 LCCP segment ids (0 = none).
// Prints one line per run: "objects_ms parts_ms objects_cpu_ms parts_cpu_ms" (wall time, then this process's
// CPU time; the parts times exclude the objects times).
#include <pcl/features/integral_image_normal.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/segmentation/euclidean_cluster_comparator.h>
#include <pcl/segmentation/lccp_segmentation.h>
#include <pcl/segmentation/organized_connected_component_segmentation.h>
#include <pcl/segmentation/organized_multi_plane_segmentation.h>
#include <pcl/segmentation/supervoxel_clustering.h>

#include <chrono>
#include <ctime>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <vector>

using PointT = pcl::PointXYZRGBA;
using Clock = std::chrono::steady_clock;

// Planes, objects: OMPS + OCCS on the whole organized cloud. Returns per-point object ids (0 = none).
static std::vector<std::int32_t> segment_objects(const pcl::PointCloud<PointT>::Ptr& cloud, int min_object) {
  pcl::IntegralImageNormalEstimation<PointT, pcl::Normal> ne;
  ne.setNormalEstimationMethod(ne.COVARIANCE_MATRIX);
  ne.setMaxDepthChangeFactor(0.02f);
  ne.setNormalSmoothingSize(10.0f);
  pcl::PointCloud<pcl::Normal>::Ptr normals(new pcl::PointCloud<pcl::Normal>);
  ne.setInputCloud(cloud);
  ne.compute(*normals);

  pcl::OrganizedMultiPlaneSegmentation<PointT, pcl::Normal, pcl::Label> mps;
  mps.setMinInliers(10000);
  mps.setAngularThreshold(pcl::deg2rad(3.0));
  mps.setDistanceThreshold(0.02);
  mps.setInputNormals(normals);
  mps.setInputCloud(cloud);
  std::vector<pcl::PlanarRegion<PointT>, Eigen::aligned_allocator<pcl::PlanarRegion<PointT>>> regions;
  std::vector<pcl::ModelCoefficients> coefficients;
  std::vector<pcl::PointIndices> inliers, label_indices, boundary_indices;
  pcl::PointCloud<pcl::Label>::Ptr labels(new pcl::PointCloud<pcl::Label>);
  mps.segmentAndRefine(regions, coefficients, inliers, labels, label_indices, boundary_indices);

  auto comparator = std::make_shared<pcl::EuclideanClusterComparator<PointT, pcl::Label>>();
  comparator->setInputCloud(cloud);
  comparator->setLabels(labels);
  // PCL 1.13's EuclideanClusterComparator::compare joins two points only when both labels ARE in the
  // "exclude" set (the test is inverted in this release), so the set passed is every label but the planes'.
  std::set<std::uint32_t> planes;
  for (std::size_t i = 0; i < label_indices.size(); ++i)
    if (label_indices[i].indices.size() > 10000) planes.insert(static_cast<std::uint32_t>(i));
  auto exclude = std::make_shared<std::set<std::uint32_t>>();
  for (const auto& l : *labels)
    if (!planes.count(l.label)) exclude->insert(l.label);
  comparator->setExcludeLabels(exclude);
  if (std::getenv("HARNESS_DEBUG")) {
    std::size_t on_planes = 0;
    for (const auto l : planes) on_planes += label_indices[l].indices.size();
    std::fprintf(stderr, "%zu planar regions, %zu labels, %zu planes, %zu points on them\n", regions.size(),
                 label_indices.size(), planes.size(), on_planes);
  }
  comparator->setDistanceThreshold(0.01f, false);
  pcl::PointCloud<pcl::Label> cluster_labels;
  std::vector<pcl::PointIndices> clusters;
  pcl::OrganizedConnectedComponentSegmentation<PointT, pcl::Label> occs(comparator);
  occs.setInputCloud(cloud);
  occs.segment(cluster_labels, clusters);

  std::vector<std::int32_t> ids(cloud->size(), 0);
  std::int32_t next = 1;
  for (const auto& c : clusters) {
    if (static_cast<int>(c.indices.size()) < min_object) continue;
    for (const auto i : c.indices) ids[i] = next;
    ++next;
  }
  return ids;
}

// Parts: supervoxels of the object points and LCCP. Returns per-point segment ids (0 = none).
static std::vector<std::int32_t> segment_parts(const pcl::PointCloud<PointT>::Ptr& cloud,
                                               const std::vector<std::int32_t>& objects) {
  const float voxel = 0.0075f, seed = 0.03f;
  // The object points as a dense cloud (PCL 1.13's adjacency octree can fail an assertion on the NaNs of
  // an organized cloud), with each point's pixel index.
  pcl::PointCloud<PointT>::Ptr object_cloud(new pcl::PointCloud<PointT>);
  std::vector<std::size_t> pixel;
  for (std::size_t i = 0; i < cloud->size(); ++i)
    if (objects[i] != 0) {
      object_cloud->push_back((*cloud)[i]);
      pixel.push_back(i);
    }
  std::vector<std::int32_t> ids(cloud->size(), 0);
  if (object_cloud->size() < 10) return ids;
  pcl::SupervoxelClustering<PointT> sv(voxel, seed);
  sv.setUseSingleCameraTransform(false);
  sv.setInputCloud(object_cloud);
  sv.setColorImportance(0.0f);
  sv.setSpatialImportance(1.0f);
  sv.setNormalImportance(4.0f);
  std::map<std::uint32_t, pcl::Supervoxel<PointT>::Ptr> supervoxels;
  sv.extract(supervoxels);
  if (supervoxels.empty()) return ids;
  std::multimap<std::uint32_t, std::uint32_t> adjacency;
  sv.getSupervoxelAdjacency(adjacency);

  pcl::LCCPSegmentation<PointT> lccp;
  lccp.setConcavityToleranceThreshold(10.0f);
  lccp.setSanityCheck(true);
  lccp.setSmoothnessCheck(true, voxel, seed, 0.1f);
  lccp.setKFactor(0);
  lccp.setMinSegmentSize(0);
  lccp.setInputSupervoxels(supervoxels, adjacency);
  lccp.segment();
  pcl::PointCloud<pcl::PointXYZL>::Ptr labelled = sv.getLabeledCloud();
  lccp.relabelCloud(*labelled);
  for (std::size_t k = 0; k < labelled->size(); ++k) ids[pixel[k]] = static_cast<std::int32_t>((*labelled)[k].label);
  return ids;
}

int main(int argc, char** argv) {
  if (argc != 5) {
    std::fprintf(stderr, "usage: %s IN OUT RUNS MIN_OBJECT\n", argv[0]);
    return 2;
  }
  const int runs = std::max(1, std::atoi(argv[3]));
  const int min_object = std::atoi(argv[4]);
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
  pcl::PointCloud<PointT>::Ptr cloud(new pcl::PointCloud<PointT>(width, height));
  for (std::size_t i = 0; i < n; ++i) {
    (*cloud)[i].x = xyz[3 * i];
    (*cloud)[i].y = xyz[3 * i + 1];
    (*cloud)[i].z = xyz[3 * i + 2];
    (*cloud)[i].rgba = 0xff808080u;
  }
  cloud->is_dense = false;

  std::vector<std::int32_t> objects, parts;
  for (int r = 0; r < runs; ++r) {
    const auto t0 = Clock::now();
    const std::clock_t c0 = std::clock();
    objects = segment_objects(cloud, min_object);
    const auto t1 = Clock::now();
    const std::clock_t c1 = std::clock();
    parts = segment_parts(cloud, objects);
    const auto t2 = Clock::now();
    const std::clock_t c2 = std::clock();
    const double cpu_ms = 1000.0 / CLOCKS_PER_SEC;
    std::printf("%.4f %.4f %.4f %.4f\n", std::chrono::duration<double, std::milli>(t1 - t0).count(),
                std::chrono::duration<double, std::milli>(t2 - t1).count(), (c1 - c0) * cpu_ms, (c2 - c1) * cpu_ms);
  }
  std::FILE* o = std::fopen(argv[2], "wb");
  if (!o) { std::perror(argv[2]); return 1; }
  std::fwrite(objects.data(), sizeof(std::int32_t), n, o);
  std::fwrite(parts.data(), sizeof(std::int32_t), n, o);
  std::fclose(o);
  return 0;
}
