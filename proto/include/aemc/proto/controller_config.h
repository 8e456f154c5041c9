// JSON form of a ControllerConfig, shared by aemc-server's plant declarations and aemc-sim.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "aemc/control/controller_unit.h"

namespace aemc::proto {

/// Parses the "controller" object of a plant declaration (docs/config.md lists every field,
/// unit, default and range). Unknown keys are errors. `path` prefixes error messages, e.g.
/// "plants[0].controller".
/// @throws std::invalid_argument "<path>.<field>: <problem> (got <value>)"; the ControllerUnit
///         constructor's own checks are run too, so a returned config always constructs.
control::ControllerConfig ParseControllerConfig(const nlohmann::json& j, const std::string& path);

/// Reads and parses a JSON file. @throws std::invalid_argument naming the file on I/O or
/// syntax errors (with the byte offset).
nlohmann::json ReadJsonFile(const std::string& file);

/// Field access helpers that name the path on error (used by every config parser).
class JsonFields {
 public:
  JsonFields(const nlohmann::json& j, std::string path);
  /// Throws if a key was never read (an unknown field).
  void RejectUnknown() const;
  bool Has(const char* key) const;
  const nlohmann::json& Raw(const char* key);
  double Number(const char* key, double def, double lo, double hi, bool lo_open = false);
  double RequiredNumber(const char* key, double lo, double hi, bool lo_open = false);
  std::int64_t Integer(const char* key, std::int64_t def, std::int64_t lo, std::int64_t hi);
  bool Boolean(const char* key, bool def);
  std::string String(const char* key, const std::string& def,
                     std::initializer_list<const char*> allowed = {});
  std::string RequiredString(const char* key);
  JsonFields Object(const char* key);  ///< {} if absent
  std::string Path(const char* key) const { return path_ + "." + key; }
  const std::string& path() const { return path_; }
  [[noreturn]] void Fail(const char* key, const std::string& what) const;

 private:
  const nlohmann::json& j_;
  std::string path_;
  std::vector<std::string> used_;
};

/// The matrix at `key` (an array of rows of numbers, all rows as long as the first).
/// @throws std::invalid_argument "<path>.<key>: ..." naming the row or entry at fault.
Eigen::MatrixXd ReadMatrix(JsonFields& f, const char* key);

}  // namespace aemc::proto
