// experiment_cfg/metadata.json files of the synthetic bank, shaped as Isaac-GR00T writes them
// (gr00t/data/schema.py DatasetMetadata, dumped with json.dump(indent=4); formats.md section 3):
// the base lists pre-training embodiments only, a fine-tune only its own `new_embodiment`.
#include "synth_detail.h"

#include <pwmerge/formats/json.h>

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

namespace pwmerge::detail {
namespace {

struct Group {
  const char* key;
  std::size_t dims;
  bool absolute;
  const char* rotation_type;  // nullptr = null
};

struct Embodiment {
  const char* tag;
  std::vector<const char*> cameras;
  std::vector<Group> state, action;
};

// The pre-training embodiments a GR00T N1.5 base describes. Key names and widths follow the
// public data configurations of these robots; the synthetic base needs their schema, not
// their exact values.
const std::vector<Embodiment>& pretraining_embodiments() {
  static const std::vector<Embodiment> list = {
      {"gr1",
       {"ego_view"},
       {{"left_arm", 7, true, nullptr}, {"right_arm", 7, true, nullptr}, {"left_hand", 6, true, nullptr},
        {"right_hand", 6, true, nullptr}, {"waist", 3, true, nullptr}},
       {{"left_arm", 7, true, nullptr}, {"right_arm", 7, true, nullptr}, {"left_hand", 6, true, nullptr},
        {"right_hand", 6, true, nullptr}, {"waist", 3, true, nullptr}}},
      {"oxe_droid",
       {"exterior_image_1", "exterior_image_2", "wrist_image"},
       {{"eef_position", 3, true, nullptr}, {"eef_rotation", 4, true, "quaternion"}, {"gripper_position", 1, true, nullptr}},
       {{"eef_position_delta", 3, false, nullptr}, {"eef_rotation_delta", 3, false, "axis_angle"}, {"gripper_position", 1, true, nullptr}}},
      {"agibot_genie1",
       {"top_head", "hand_left", "hand_right"},
       {{"left_arm_joint_position", 7, true, nullptr}, {"right_arm_joint_position", 7, true, nullptr},
        {"left_effector_position", 1, true, nullptr}, {"right_effector_position", 1, true, nullptr},
        {"head_position", 2, true, nullptr}, {"waist_position", 2, true, nullptr}},
       {{"left_arm_joint_position", 7, true, nullptr}, {"right_arm_joint_position", 7, true, nullptr},
        {"left_effector_position", 1, true, nullptr}, {"right_effector_position", 1, true, nullptr},
        {"head_position", 2, true, nullptr}, {"waist_position", 2, true, nullptr}}},
  };
  return list;
}

// The fine-tuning dataset of every synthetic expert: a single-arm robot with a wrist camera
// (LIBERO-like), absolute joint state, delta end-effector actions.
const Embodiment& new_embodiment() {
  static const Embodiment e = {"new_embodiment",
                               {"image", "wrist_image"},
                               {{"single_arm", 7, true, nullptr}, {"gripper", 2, true, nullptr}},
                               {{"eef_delta", 6, false, nullptr}, {"gripper", 1, true, nullptr}}};
  return e;
}

constexpr std::size_t kSamplesPerTask = 256;

// numpy's default quantile (linear interpolation between order statistics).
double quantile(const std::vector<double>& sorted, double q) {
  const double at = q * static_cast<double>(sorted.size() - 1);
  const auto lo = static_cast<std::size_t>(at);
  const std::size_t hi = std::min(lo + 1, sorted.size() - 1);
  return sorted[lo] + (at - static_cast<double>(lo)) * (sorted[hi] - sorted[lo]);
}

// The six statistics LeRobot computes per dimension (std with ddof 0, as numpy's default).
Json statistics_of(const std::vector<std::vector<double>>& per_dim) {
  Json max = Json::array(), min = Json::array(), mean = Json::array(), sd = Json::array(), q01 = Json::array(), q99 = Json::array();
  for (const auto& values : per_dim) {
    std::vector<double> sorted = values;
    std::sort(sorted.begin(), sorted.end());
    double sum = 0;
    for (double v : values) sum += v;
    const double m = sum / static_cast<double>(values.size());
    double ss = 0;
    for (double v : values) ss += (v - m) * (v - m);
    max.push_back(sorted.back());
    min.push_back(sorted.front());
    mean.push_back(m);
    sd.push_back(std::sqrt(ss / static_cast<double>(values.size())));
    q01.push_back(quantile(sorted, 0.01));
    q99.push_back(quantile(sorted, 0.99));
  }
  return Json{{"max", max}, {"min", min}, {"mean", mean}, {"std", sd}, {"q01", q01}, {"q99", q99}};
}

// Samples of one group's dimensions over the given tasks: each task moves around its own
// operating point (tasks of one robot overlap but differ), so the statistics of the union
// differ from any single task's.
Json group_statistics(std::uint64_t seed, const std::string& tag, const std::string& modality, const Group& g,
                      const std::vector<std::size_t>& tasks) {
  std::vector<std::vector<double>> per_dim(g.dims);
  for (const std::size_t task : tasks) {
    Rng rng = rng_for(seed, "metadata/" + tag + "/" + modality + "/" + g.key, task);
    std::vector<double> centre(g.dims), spread(g.dims);
    for (std::size_t d = 0; d < g.dims; ++d) {
      centre[d] = 0.6 * rng.uniform();
      spread[d] = 0.15 + 0.1 * (rng.uniform() + 1.0);
    }
    for (std::size_t s = 0; s < kSamplesPerTask; ++s)
      for (std::size_t d = 0; d < g.dims; ++d) {
        // A sum of three uniforms: bell-shaped and bounded, with no libm call.
        const double z = (rng.uniform() + rng.uniform() + rng.uniform()) / 3.0;
        per_dim[d].push_back(centre[d] + spread[d] * 3.0 * z);
      }
  }
  return statistics_of(per_dim);
}

Json embodiment_entry(std::uint64_t seed, const Embodiment& e, const std::vector<std::size_t>& tasks) {
  Json state_stats = Json::object(), action_stats = Json::object();
  for (const auto& g : e.state) state_stats[g.key] = group_statistics(seed, e.tag, "state", g, tasks);
  for (const auto& g : e.action) action_stats[g.key] = group_statistics(seed, e.tag, "action", g, tasks);
  Json video = Json::object(), state = Json::object(), action = Json::object();
  for (const char* camera : e.cameras) video[camera] = {{"resolution", {256, 256}}, {"channels", 3}, {"fps", 20.0}};
  auto modality = [](const Group& g) {
    return Json{{"absolute", g.absolute},
                {"rotation_type", g.rotation_type ? Json(g.rotation_type) : Json(nullptr)},
                {"shape", {g.dims}},
                {"continuous", true}};
  };
  for (const auto& g : e.state) state[g.key] = modality(g);
  for (const auto& g : e.action) action[g.key] = modality(g);
  return Json{{"statistics", {{"state", state_stats}, {"action", action_stats}}},
              {"modalities", {{"video", video}, {"state", state}, {"action", action}}},
              {"embodiment_tag", e.tag}};
}

}  // namespace

std::string synth_base_metadata(std::uint64_t seed) {
  Json doc = Json::object();
  for (const auto& e : pretraining_embodiments()) doc[e.tag] = embodiment_entry(seed, e, {0});
  return doc.dump(4);
}

std::string synth_expert_metadata(std::uint64_t seed, const std::vector<std::size_t>& tasks) {
  return Json{{new_embodiment().tag, embodiment_entry(seed, new_embodiment(), tasks)}}.dump(4);
}

}  // namespace pwmerge::detail
