// File helpers for the tool boundary: JSON reading with actionable errors, atomic writes.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

namespace hygipo {

/// Parses a JSON file; InputError names the file, the problem (missing, unreadable, syntax with
/// byte position) and what to do.
nlohmann::json read_json_file(const std::string& path, const std::string& what);
/// Writes via a temporary file and rename, so a crash never leaves a half-written file.
void write_text_file_atomic(const std::string& path, const std::string& content);
std::string read_text_file(const std::string& path, const std::string& what);

}  // namespace hygipo
