#include <pwmerge/module_overrides.h>

namespace pwmerge {
namespace {

class OverriddenMerge final : public Merge {
 public:
  OverriddenMerge(std::unique_ptr<Merge> default_merge, std::vector<ModuleOverride> overrides)
      : default_(std::move(default_merge)), overrides_(std::move(overrides)) {}

  ModuleUpdate update(const BankModule& module) const override {
    const int k = override_of(module);
    if (k < 0) return default_->update(module);
    ModuleUpdate u = overrides_[static_cast<std::size_t>(k)].merge->update(module);
    u.diagnostics["override"] = k;
    return u;
  }
  std::uint64_t rank(const BankModule& module) const override {
    const int k = override_of(module);
    return k < 0 ? default_->rank(module) : overrides_[static_cast<std::size_t>(k)].merge->rank(module);
  }
  Json record() const override {
    Json r = default_->record();
    Json list = Json::array();
    for (const auto& o : overrides_) {
      Json entry = {{"modules", o.modules.text()}};
      for (const auto& [key, value] : o.parameters.items()) entry[key] = value;
      list.push_back(std::move(entry));
    }
    r["overrides"] = std::move(list);
    return r;
  }
  std::uint64_t working_set_bytes(const BankModule& module) const override {
    const int k = override_of(module);
    return k < 0 ? default_->working_set_bytes(module) : overrides_[static_cast<std::size_t>(k)].merge->working_set_bytes(module);
  }
  bool dense_updates() const override {
    bool dense = default_->dense_updates();
    for (const auto& o : overrides_) dense = dense || o.merge->dense_updates();
    return dense;
  }

 private:
  int override_of(const BankModule& module) const {
    for (std::size_t k = 0; k < overrides_.size(); ++k)
      if (overrides_[k].modules.full_match(module.module)) return static_cast<int>(k);
    return -1;
  }
  std::unique_ptr<Merge> default_;
  std::vector<ModuleOverride> overrides_;
};

}  // namespace

std::unique_ptr<Merge> make_overridden_merge(std::unique_ptr<Merge> default_merge, std::vector<ModuleOverride> overrides) {
  if (overrides.empty()) return default_merge;
  return std::make_unique<OverriddenMerge>(std::move(default_merge), std::move(overrides));
}

}  // namespace pwmerge
