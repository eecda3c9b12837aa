#include "hygipo/io.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <vector>

#include "hygipo/types.hpp"

namespace hygipo {

std::string read_text_file(const std::string& path, const std::string& what) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec))
    throw InputError(what + " " + path + ": file not found (check the path)");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(what + " " + path + ": cannot be opened (check permissions)");
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

namespace {

using json = nlohmann::json;

/// "line L, column C (byte B)" of a 0-based byte offset into text.
std::string position_of(const std::string& text, std::size_t byte) {
  byte = std::min(byte, text.size());
  std::size_t line = 1, column = 1;
  for (std::size_t i = 0; i < byte; ++i) {
    if (text[i] == '\n') {
      ++line;
      column = 1;
    } else {
      ++column;
    }
  }
  return "line " + std::to_string(line) + ", column " + std::to_string(column) + " (byte " +
         std::to_string(byte) + ")";
}

/// A SAX pass that builds nothing: it finds what nlohmann's DOM parser would accept silently
/// (duplicate keys: last wins) or report without a position (number overflow), and records the
/// first problem as a complete message. Parsing stops there.
class Checker final : public nlohmann::json_sax<json> {
 public:
  explicit Checker(const std::string& text) : text_(text) {}
  const std::string& problem() const { return problem_; }

  bool null() override { return value(); }
  bool boolean(bool) override { return value(); }
  bool number_integer(number_integer_t) override { return value(); }
  bool number_unsigned(number_unsigned_t) override { return value(); }
  bool number_float(number_float_t, const string_t&) override { return value(); }
  bool string(string_t&) override { return value(); }
  bool binary(binary_t&) override { return value(); }
  bool start_object(std::size_t) override { return open(true); }
  bool end_object() override { return close(); }
  bool start_array(std::size_t) override { return open(false); }
  bool end_array() override { return close(); }

  bool key(string_t& k) override {
    Frame& f = frames_.back();
    f.key = k;
    if (!f.keys.insert(k).second) {
      problem_ = "key \"" + path() + "\" appears twice in the same object (delete one of them)";
      return false;
    }
    return true;
  }

  bool parse_error(std::size_t position, const std::string& last_token,
                   const nlohmann::detail::exception& ex) override {
    if (ex.id == 406) {  // out_of_range.406: the number does not fit a double
      const std::size_t start = position >= last_token.size() ? position - last_token.size() : 0;
      problem_ = "number " + last_token + " at " + position_of(text_, start) +
                 " is outside the range of a double (write a finite number, |x| < 1.7e308)";
    } else {
      // nlohmann's message reads "[json.exception.parse_error.101] parse error at line …:
      // syntax error while parsing …"; keep its reason, state the position ourselves.
      std::string reason = ex.what();
      const std::size_t colon = reason.find(": ");
      if (colon != std::string::npos) reason = reason.substr(colon + 2);
      const std::size_t at = position > 0 ? position - 1 : 0;
      problem_ = "not valid JSON at " + position_of(text_, at) + ": " + reason +
                 " (fix the syntax there)";
    }
    return false;
  }

 private:
  struct Frame {
    bool object;
    std::set<std::string> keys;  // objects: keys seen so far
    std::string key;             // objects: the current key
    std::size_t count = 0;       // arrays: elements seen so far
  };

  /// Called at the start of every value: counts array elements for the path.
  void element() {
    if (!frames_.empty() && !frames_.back().object) ++frames_.back().count;
  }
  bool value() {
    element();
    return true;
  }
  bool open(bool object) {
    element();
    if (static_cast<int>(frames_.size()) >= kMaxJsonDepth) {
      problem_ = "nested deeper than " + std::to_string(kMaxJsonDepth) + " levels at \"" +
                 path() + "\" (flatten the document)";
      return false;
    }
    frames_.push_back(Frame{object, {}, {}, 0});
    return true;
  }
  bool close() {
    frames_.pop_back();
    return true;
  }
  /// Dotted path of the current position: experiment.trials, task.training_waypoints[2].
  std::string path() const {
    std::string p;
    for (const Frame& f : frames_) {
      if (f.object) {
        p += (p.empty() ? "" : ".") + f.key;
      } else if (f.count > 0) {
        p += "[" + std::to_string(f.count - 1) + "]";
      }
    }
    return p;
  }

  const std::string& text_;
  std::vector<Frame> frames_;
  std::string problem_;
};

}  // namespace

json parse_json_text(const std::string& text, const std::string& source) {
  try {
    Checker checker(text);
    if (!json::sax_parse(text, &checker)) {
      if (checker.problem().empty())
        throw InputError(source + ": not valid JSON (fix the syntax)");
      throw InputError(source + ": " + checker.problem());
    }
    // The checker accepted the text, so the DOM parse sees a valid document.
    return json::parse(text);
  } catch (const json::exception& e) {
    // Defensive: whatever nlohmann rejects is still bad input of this source, never an
    // internal error.
    throw InputError(source + ": cannot be read as JSON: " + e.what() + " (fix the file)");
  }
}

json read_json_file(const std::string& path, const std::string& what) {
  return parse_json_text(read_text_file(path, what), what + " " + path);
}

std::string output_error_message(const std::string& verb, const std::string& path, int err) {
  std::string fix;
  switch (err) {
    case ENOSPC:
    case EDQUOT:
    case EFBIG: fix = "free disk space or raise the limit, or write elsewhere"; break;
    case EACCES:
    case EPERM: fix = "check the permissions, or write elsewhere"; break;
    case EROFS: fix = "the file system is read-only; write elsewhere"; break;
    case ENOTDIR: fix = "a part of the path is a file, not a directory; choose another path"; break;
    case EEXIST: fix = "something is in the way (a file or a dangling symbolic link); remove it or choose another path"; break;
    case EISDIR: fix = "the path is a directory; name a file"; break;
    case ENOENT: fix = "a part of the path is missing (a dangling symbolic link?); choose another path"; break;
    default: fix = "choose another path"; break;
  }
  return "cannot " + verb + " " + path + ": " + std::strerror(err) + " (" + fix + ")";
}

void write_text_file_atomic(const std::string& path, const std::string& content) {
  const std::string tmp = path + ".tmp";
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) throw OutputError(output_error_message("write", tmp, errno));
  auto fail = [&](int err, const std::string& what) {
    ::unlink(tmp.c_str());  // never leave a partial PATH.tmp behind
    throw OutputError(output_error_message("write", what, err));
  };
  size_t done = 0;
  while (done < content.size()) {
    const ssize_t k = ::write(fd, content.data() + done, content.size() - done);
    if (k < 0 && errno == EINTR) continue;
    if (k <= 0) {
      const int err = k < 0 ? errno : EIO;
      ::close(fd);
      fail(err, tmp);
    }
    done += static_cast<size_t>(k);
  }
  if (::close(fd) != 0) fail(errno, tmp);
  if (::rename(tmp.c_str(), path.c_str()) != 0) fail(errno, path);
}

void create_directories_or_explain(const std::string& path) {
  std::error_code ec;
  std::filesystem::create_directories(path, ec);
  if (ec) throw OutputError(output_error_message("create directory", path, ec.value()));
  if (!std::filesystem::is_directory(path, ec))
    throw OutputError(output_error_message("create directory", path, ENOTDIR));
}

}  // namespace hygipo
