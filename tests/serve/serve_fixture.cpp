#include "serve/serve_fixture.h"

namespace pwmerge::test {

TinyRoutingBank::TinyRoutingBank(const Selection& selection) {
  std::vector<PeftAdapter> adapters;
  for (std::size_t t = 0; t < names.size(); ++t) {
    ExpertSpec spec{names[t], lora_config(2, 4, {"to_k"}), {}, ""};
    for (std::size_t l = 0; l < layers.size(); ++l)
      spec.factors[layers[l]] = {random_matrix(2, kTinyWidth, 100 + 10 * t + l), random_matrix(5, 2, 200 + 10 * t + l)};
    folders.push_back(write_expert(dir.path(), spec));
    adapters.push_back(PeftAdapter::open(folders.back()));
  }
  bank.emplace(ExpertBank::build(std::move(adapters), nullptr));
  RouterOptions options;
  options.layers = kTinyLayers;
  options.selection = selection;
  router.emplace(Router::build(*bank, options));
}

std::vector<float> context_values(std::uint64_t tokens, std::uint64_t width, std::uint64_t seed) {
  const Eigen::MatrixXd m = random_matrix(static_cast<Eigen::Index>(tokens), static_cast<Eigen::Index>(width), seed);
  std::vector<float> values;
  for (Eigen::Index i = 0; i < m.rows(); ++i)
    for (Eigen::Index j = 0; j < m.cols(); ++j) values.push_back(static_cast<float>(m(i, j)));
  return values;
}

}  // namespace pwmerge::test
