// JSON -> ControllerConfig with errors that name the field and the value.
#include "aemc/proto/controller_config.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace aemc::proto {

using nlohmann::json;

JsonFields::JsonFields(const json& j, std::string path) : j_(j), path_(std::move(path)) {
  if (!j_.is_object()) {
    throw std::invalid_argument(path_ + ": must be a JSON object (got " + j_.dump() + ")");
  }
}

void JsonFields::Fail(const char* key, const std::string& what) const {
  throw std::invalid_argument(Path(key) + ": " + what);
}

bool JsonFields::Has(const char* key) const { return j_.contains(key); }

const json& JsonFields::Raw(const char* key) {
  used_.emplace_back(key);
  return j_.at(key);
}

void JsonFields::RejectUnknown() const {
  for (auto it = j_.begin(); it != j_.end(); ++it) {
    if (std::find(used_.begin(), used_.end(), it.key()) == used_.end()) {
      throw std::invalid_argument(path_ + "." + it.key() + ": unknown field");
    }
  }
}

namespace {
std::string Dump(const json& v) {
  std::string s = v.dump();
  if (s.size() > 60) s = s.substr(0, 57) + "...";
  return s;
}
}  // namespace

double JsonFields::Number(const char* key, double def, double lo, double hi, bool lo_open) {
  if (!Has(key)) return def;
  return RequiredNumber(key, lo, hi, lo_open);
}

double JsonFields::RequiredNumber(const char* key, double lo, double hi, bool lo_open) {
  if (!Has(key)) Fail(key, "required number is missing");
  const json& v = Raw(key);
  if (!v.is_number()) Fail(key, "must be a number (got " + Dump(v) + ")");
  const double x = v.get<double>();
  const bool below = lo_open ? !(x > lo) : !(x >= lo);
  if (!std::isfinite(x) || below || x > hi) {
    std::ostringstream os;
    os << "must be in " << (lo_open ? "(" : "[") << lo << ", " << hi << "] (got " << Dump(v)
       << ")";
    Fail(key, os.str());
  }
  return x;
}

std::int64_t JsonFields::Integer(const char* key, std::int64_t def, std::int64_t lo,
                                 std::int64_t hi) {
  if (!Has(key)) return def;
  const json& v = Raw(key);
  if (!v.is_number_integer()) Fail(key, "must be an integer (got " + Dump(v) + ")");
  const std::int64_t x = v.is_number_unsigned()
                             ? static_cast<std::int64_t>(std::min<std::uint64_t>(
                                   v.get<std::uint64_t>(), static_cast<std::uint64_t>(INT64_MAX)))
                             : v.get<std::int64_t>();
  if (x < lo || x > hi) {
    Fail(key, "must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "] (got " +
                  Dump(v) + ")");
  }
  return x;
}

bool JsonFields::Boolean(const char* key, bool def) {
  if (!Has(key)) return def;
  const json& v = Raw(key);
  if (!v.is_boolean()) Fail(key, "must be true or false (got " + Dump(v) + ")");
  return v.get<bool>();
}

std::string JsonFields::String(const char* key, const std::string& def,
                               std::initializer_list<const char*> allowed) {
  if (!Has(key)) return def;
  const json& v = Raw(key);
  if (!v.is_string()) Fail(key, "must be a string (got " + Dump(v) + ")");
  std::string s = v.get<std::string>();
  if (allowed.size() > 0) {
    bool ok = false;
    std::string list;
    for (const char* a : allowed) {
      ok = ok || s == a;
      list += (list.empty() ? "" : ", ") + std::string("\"") + a + "\"";
    }
    if (!ok) Fail(key, "must be one of " + list + " (got " + Dump(v) + ")");
  }
  return s;
}

std::string JsonFields::RequiredString(const char* key) {
  if (!Has(key)) Fail(key, "required string is missing");
  return String(key, "");
}

JsonFields JsonFields::Object(const char* key) {
  static const json kEmpty = json::object();
  if (!Has(key)) return JsonFields(kEmpty, Path(key));
  return JsonFields(Raw(key), Path(key));
}

json ReadJsonFile(const std::string& file) {
  std::ifstream in(file);
  if (!in) throw std::invalid_argument(file + ": cannot open the file");
  try {
    return json::parse(in);
  } catch (const json::parse_error& e) {
    throw std::invalid_argument(file + ": invalid JSON at byte " + std::to_string(e.byte) +
                                ": " + e.what());
  }
}

Eigen::MatrixXd ReadMatrix(JsonFields& f, const char* key) {
  if (!f.Has(key)) f.Fail(key, "required matrix (array of rows) is missing");
  const json& v = f.Raw(key);
  if (!v.is_array() || v.empty() || !v[0].is_array() || v[0].empty()) {
    f.Fail(key, "must be a non-empty array of non-empty rows (got " + Dump(v) + ")");
  }
  const std::size_t cols = v[0].size();
  Eigen::MatrixXd m(static_cast<Eigen::Index>(v.size()), static_cast<Eigen::Index>(cols));
  for (std::size_t r = 0; r < v.size(); ++r) {
    if (!v[r].is_array() || v[r].size() != cols) {
      f.Fail(key, "row " + std::to_string(r) + " must have " + std::to_string(cols) +
                      " entries (got " + Dump(v[r]) + ")");
    }
    for (std::size_t c = 0; c < cols; ++c) {
      if (!v[r][c].is_number()) {
        f.Fail(key, "entry [" + std::to_string(r) + "][" + std::to_string(c) +
                        "] must be a number (got " + Dump(v[r][c]) + ")");
      }
      m(static_cast<Eigen::Index>(r), static_cast<Eigen::Index>(c)) = v[r][c].get<double>();
    }
  }
  return m;
}

namespace {

control::ContinuousEigenvalues Eigenvalues(JsonFields& f, const char* key) {
  if (!f.Has(key)) f.Fail(key, "required list of eigenvalues [rad/s] is missing");
  const json& v = f.Raw(key);
  if (!v.is_array() || v.empty()) f.Fail(key, "must be a non-empty array (got " + Dump(v) + ")");
  control::ContinuousEigenvalues out;
  for (std::size_t i = 0; i < v.size(); ++i) {
    const json& e = v[i];
    const std::string where = std::string(key) + "[" + std::to_string(i) + "]";
    if (e.is_number()) {
      out.emplace_back(e.get<double>(), 0.0);
    } else if (e.is_array() && e.size() == 2 && e[0].is_number() && e[1].is_number()) {
      out.emplace_back(e[0].get<double>(), e[1].get<double>());
    } else {
      f.Fail(where.c_str(), "must be a number or a [re, im] pair (got " + Dump(e) + ")");
    }
  }
  return out;
}

control::VecU Vector(JsonFields& f, const char* key, int n, double def) {
  if (!f.Has(key)) return control::VecU::Constant(n, def);
  const json& v = f.Raw(key);
  if (!v.is_array() || static_cast<int>(v.size()) != n) {
    f.Fail(key, "must be an array of " + std::to_string(n) + " numbers (got " + Dump(v) + ")");
  }
  control::VecU out(n);
  for (int i = 0; i < n; ++i) {
    const json& e = v[static_cast<std::size_t>(i)];
    if (!e.is_number() || !std::isfinite(e.get<double>())) {
      f.Fail(key, "entry " + std::to_string(i) + " must be a finite number (got " + Dump(e) + ")");
    }
    out(i) = e.get<double>();
  }
  return out;
}

control::Discretization Disc(JsonFields& f) {
  return f.String("discretization", "zoh", {"zoh", "euler"}) == "euler"
             ? control::Discretization::kEuler
             : control::Discretization::kZoh;
}

control::EigenMapConfig Mapping(JsonFields& f) {
  control::EigenMapConfig m;
  m.kind = f.String("mapping", "exact", {"exact", "euler"}) == "euler"
               ? control::EigenMapping::kEulerComplementary
               : control::EigenMapping::kExact;
  m.gamma_max = f.Number("gamma_max", 1.0, 0.0, 2.0, true);
  return m;
}

}  // namespace

control::ControllerConfig ParseControllerConfig(const json& j, const std::string& path) {
  JsonFields f(j, path);
  control::ControllerConfig c;
  {
    JsonFields m = f.Object("model");
    const std::string kind = m.String("kind", "", {"mass", "rotary", "matrices"});
    if (kind.empty()) m.Fail("kind", "required: \"mass\", \"rotary\" or \"matrices\"");
    try {
      if (kind == "mass") {
        c.model = control::MakeMassModel(m.RequiredNumber("mass_kg", 0.0, 1e9, true));
      } else if (kind == "rotary") {
        c.model = control::MakeRotaryModel(m.RequiredNumber("inertia_kg_m2", 0.0, 1e9, true));
      } else {
        const int nc = static_cast<int>(m.Integer("nc", 0, 1, control::kMaxStates));
        if (nc == 0) m.Fail("nc", "required integer (number of controllable states) is missing");
        const Eigen::MatrixXd A = ReadMatrix(m, "A"), B = ReadMatrix(m, "B"),
                              C = ReadMatrix(m, "C");
        const Eigen::MatrixXd G =
            m.Has("G") ? ReadMatrix(m, "G") : Eigen::MatrixXd::Identity(A.rows(), A.rows());
        const Eigen::MatrixXd F = m.Has("F") ? ReadMatrix(m, "F") : C;
        c.model = control::EmbeddedModel::FromMatrices(A, B, C, G, F, nc);
      }
    } catch (const std::invalid_argument& e) {
      const std::string what = e.what();
      if (what.rfind(path, 0) == 0) throw;
      throw std::invalid_argument(m.path() + ": " + what);
    }
    m.RejectUnknown();
  }
  {
    JsonFields e = f.Object("eso");
    c.eso.kind = e.String("kind", "static", {"static", "dynamic"}) == "dynamic"
                     ? control::EsoKind::kDynamic
                     : control::EsoKind::kStatic;
    c.eso.discretization = Disc(e);
    c.eso.mapping = Mapping(e);
    c.eso.eigenvalues_rad_s = Eigenvalues(e, "eigenvalues_rad_s");
    c.eso.gain_interval_max_s = e.Number("gain_interval_max_s", 0.0, 0.0, 3600.0);
    c.eso.gain_gap_min_s = e.Number("gain_gap_min_s", 0.0, 0.0, 3600.0);
    e.RejectUnknown();
  }
  {
    JsonFields l = f.Object("control");
    c.law.discretization = Disc(l);
    c.law.mapping = Mapping(l);
    c.law.eigenvalues_rad_s = Eigenvalues(l, "eigenvalues_rad_s");
    c.law.u_min = Vector(l, "u_min", c.model.nu, -1e300);
    c.law.u_max = Vector(l, "u_max", c.model.nu, 1e300);
    l.RejectUnknown();
  }
  {
    JsonFields r = f.Object("reference");
    c.reference.v_max = r.Number("v_max", 1.0, 0.0, 1e9, true);
    c.reference.a_max = r.Number("a_max", 1.0, 0.0, 1e9, true);
    r.RejectUnknown();
  }
  {
    JsonFields t = f.Object("interval");
    c.interval.min_interval_s = t.Number("min_interval_s", 1e-6, 0.0, 1.0);
    c.interval.max_interval_s = t.Number("max_interval_s", 5.0, 0.0, 3600.0, true);
    t.RejectUnknown();
  }
  // channel_rows, and channel_sizes (rows per channel: a multi-row sensor; the unit checks
  // both against the model).
  const auto int_list = [&](const char* name, std::vector<int>* out) {
    if (!f.Has(name)) return;
    const json& v = f.Raw(name);
    if (!v.is_array() || v.empty()) f.Fail(name, "must be a non-empty array");
    out->clear();
    for (const auto& e : v) {
      if (!e.is_number_integer()) f.Fail(name, "entries must be integers");
      out->push_back(e.get<int>());
    }
  };
  int_list("channel_rows", &c.channel_rows);
  int_list("channel_sizes", &c.channel_sizes);
  c.history_capacity = static_cast<std::size_t>(f.Integer("history_capacity", 64, 2, 4096));
  c.command_capacity = static_cast<std::size_t>(f.Integer("command_capacity", 256, 2, 4096));
  c.predict_to_apply = f.Boolean("predict_to_apply", true);
  c.estimate_for_command =
      f.String("estimate_for_command", "filtered", {"filtered", "predictor"}) == "predictor"
          ? control::CommandEstimate::kPredictor
          : control::CommandEstimate::kFiltered;
  c.resync_after_rejects = static_cast<int>(f.Integer("resync_after_rejects", 5, 0, 1000000));
  f.RejectUnknown();
  try {
    control::ControllerUnit probe(c);  // runs every set-up check
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(path + ": " + e.what());
  }
  return c;
}

}  // namespace aemc::proto
