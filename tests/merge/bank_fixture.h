// Builders for small, hand-checkable banks: a base checkpoint and PEFT expert folders on disk.
#pragma once

#include "util/test_util.h"

#include <pwmerge/bank.h>
#include <pwmerge/formats/json.h>

#include <Eigen/Dense>

#include <map>
#include <string>
#include <vector>

namespace pwmerge::test {

struct ExpertSpec {
  std::string name;
  Json config;  // adapter_config.json
  // module -> (lora_A [r, in], lora_B [out, r]) as stored in the file
  std::map<std::string, std::pair<Eigen::MatrixXd, Eigen::MatrixXd>> factors;
  std::string metadata;  // experiment_cfg/metadata.json; empty = none
};

Json lora_config(std::uint64_t r, double alpha, const std::vector<std::string>& targets);

// Writes DIR/<name>/ as a PEFT folder.
std::string write_expert(const std::string& dir, const ExpertSpec& spec);

// A base checkpoint folder with the given 2-D tensors (F32 unless told) in one or two shards.
struct BaseSpec {
  std::map<std::string, Eigen::MatrixXd> weights;  // name -> matrix
  Dtype dtype = Dtype::kF32;
  bool sharded = true;  // two shards + index; the second holds the tensors with "frozen" in the name
  std::string metadata;
};
std::string write_base(const std::string& folder, const BaseSpec& spec);

std::string tiny_metadata(double q99 = 1.0);

// `experts` experts e0, e1, ... in DIR/experts, each adapting one module "blk.q" (12 x 14) at
// rank 3 (lora_alpha 6) with random factors seeded from `seed`; no base.
ExpertBank one_module_bank(const std::string& dir, int experts, std::uint64_t seed = 10);

// A matrix written row by row: mat({{1, 2}, {3, 4}}).
inline Eigen::MatrixXd mat(std::initializer_list<std::initializer_list<double>> rows) {
  Eigen::MatrixXd m(static_cast<Eigen::Index>(rows.size()), static_cast<Eigen::Index>(rows.begin()->size()));
  Eigen::Index i = 0;
  for (const auto& row : rows) {
    Eigen::Index j = 0;
    for (const double v : row) m(i, j++) = v;
    ++i;
  }
  return m;
}

}  // namespace pwmerge::test
