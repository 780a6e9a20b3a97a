#include "convert.h"

#include "errors.h"

namespace pwmerge::python {
namespace py = pybind11;

py::object to_python(const Json& value) {
  switch (value.type()) {
    case Json::value_t::object: {
      py::dict out;
      for (const auto& [key, item] : value.items()) out[py::str(key)] = to_python(item);
      return out;
    }
    case Json::value_t::array: {
      py::list out;
      for (const auto& item : value) out.append(to_python(item));
      return out;
    }
    case Json::value_t::string: return py::str(value.get_ref<const std::string&>());
    case Json::value_t::boolean: return py::bool_(value.get<bool>());
    case Json::value_t::number_integer: return py::int_(value.get<std::int64_t>());
    case Json::value_t::number_unsigned: return py::int_(value.get<std::uint64_t>());
    case Json::value_t::number_float: return py::float_(value.get<double>());
    default: return py::none();
  }
}

Json to_json(const py::handle& value, const std::string& what) {
  if (value.is_none()) return nullptr;
  if (py::isinstance<py::bool_>(value)) return value.cast<bool>();
  if (py::isinstance<py::int_>(value)) return value.cast<std::int64_t>();
  if (py::isinstance<py::float_>(value)) return value.cast<double>();
  if (py::isinstance<py::str>(value)) return value.cast<std::string>();
  if (py::isinstance<py::dict>(value)) {
    Json out = Json::object();
    for (const auto& [key, item] : value.cast<py::dict>()) {
      if (!py::isinstance<py::str>(key)) throw_usage(what + ": keys must be strings");
      const std::string name = key.cast<std::string>();
      out[name] = to_json(item, what + "[" + name + "]");
    }
    return out;
  }
  if (py::isinstance<py::list>(value) || py::isinstance<py::tuple>(value)) {
    Json out = Json::array();
    std::size_t i = 0;
    for (const auto& item : value) out.push_back(to_json(item, what + "[" + std::to_string(i++) + "]"));
    return out;
  }
  throw_usage(what + ": " + py::str(py::type::of(value)).cast<std::string>() + " cannot be written as JSON");
}

}  // namespace pwmerge::python
