// File helpers for the tool boundary: JSON reading with actionable errors, atomic writes.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "hygipo/types.hpp"

namespace hygipo {

/// Deepest nesting of arrays/objects accepted in any JSON the tool reads. hygipo's own files
/// nest at most a handful of levels; the limit keeps hostile input from exhausting the stack
/// of recursive code that walks the document.
inline constexpr int kMaxJsonDepth = 128;

/// Parses JSON text. Any problem is an InputError naming `source` (e.g. "config x.json"),
/// the position (line, column, byte) where the text stops being acceptable and the fix:
/// syntax errors, numbers outside the range of a double (1e999), nesting deeper than
/// kMaxJsonDepth, and a key that appears twice in the same object (named by its dotted path;
/// JSON readers disagree on which copy wins, so neither is guessed).
nlohmann::json parse_json_text(const std::string& text, const std::string& source);
/// Reads and parses a JSON file (parse_json_text); InputError names `what` and the file.
nlohmann::json read_json_file(const std::string& path, const std::string& what);
/// A file or directory that cannot be written (permissions, read-only file system, a path
/// under a file, a dangling symbolic link, a full disk): exit 2 like bad input, with the path
/// and the system's reason (strerror) in the message, never "internal error".
class OutputError : public InputError {
 public:
  using InputError::InputError;
};

/// "cannot write PATH: REASON (FIX)" for errno `err`, the fix matched to the reason.
std::string output_error_message(const std::string& verb, const std::string& path, int err);

/// Writes via a temporary file PATH.tmp and rename, so a crash never leaves a half-written
/// file. Any failure (open, write, close, rename) removes PATH.tmp and throws OutputError
/// naming the path and strerror(errno); PATH itself is unchanged.
void write_text_file_atomic(const std::string& path, const std::string& content);
/// mkdir -p with OutputError (path, strerror) instead of std::filesystem_error.
void create_directories_or_explain(const std::string& path);
std::string read_text_file(const std::string& path, const std::string& what);

}  // namespace hygipo
