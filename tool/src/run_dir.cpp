#include "hygipo/run_dir.hpp"

#include <fcntl.h>
#include <signal.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>

#include "hygipo/io.hpp"

namespace hygipo::app {

namespace fs = std::filesystem;

namespace {

/// Opens and locks `dir`; refuses if another process holds the lock.
int lock_directory(const std::string& dir, const std::string& flag) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) throw OutputError(output_error_message("open directory", dir, errno));
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    if (err != ENOLCK && err != EOPNOTSUPP && err != EINVAL) ::close(fd);
    if (err == EWOULDBLOCK)
      throw InputError(flag + " " + dir +
                       ": another hygipo train is writing to this directory right now; wait for "
                       "it to end or choose another directory");
    // A file system without flock (some network mounts): run unlocked; for a new run the mkdir
    // of the final directory is still the claim.
    if (err == ENOLCK || err == EOPNOTSUPP || err == EINVAL) return fd;
    throw OutputError(output_error_message("lock directory", dir, err));
  }
  return fd;
}

}  // namespace

RunDirectory RunDirectory::claim_new(const std::string& out) {
  fs::path p(out);
  if (p.filename().empty() && p.has_parent_path()) p = p.parent_path();  // "runs/x/" is runs/x
  const std::string dir = p.string();
  std::error_code ec;
  if (fs::is_symlink(p, ec) && !fs::exists(p, ec))
    throw OutputError("cannot create --out " + dir + ": it is a symbolic link to " +
                      fs::read_symlink(p, ec).string() +
                      ", which does not exist (remove the link or choose another directory)");
  if (p.has_parent_path() && !p.parent_path().empty())
    create_directories_or_explain(p.parent_path().string());
  bool created = false;
  if (::mkdir(dir.c_str(), 0777) == 0) {
    created = true;
  } else if (errno != EEXIST) {
    throw OutputError(output_error_message("create directory", dir, errno));
  } else if (!fs::is_directory(p, ec)) {
    throw InputError("--out " + dir + " exists and is not a directory");
  }
  const int fd = lock_directory(dir, "--out");
  RunDirectory claimed(dir, fd, created);
  // Under the lock: a run that got here first has already written into it.
  if (!fs::is_empty(p, ec) || ec)
    throw InputError("--out " + dir +
                     " already exists and is not empty; choose a new directory, or continue "
                     "that run with --resume " + shell_quote(dir));
  return claimed;
}

RunDirectory RunDirectory::claim_existing(const std::string& dir) {
  return RunDirectory(dir, lock_directory(dir, "--resume"), false);
}

RunDirectory::RunDirectory(RunDirectory&& o) noexcept
    : dir_(std::move(o.dir_)), fd_(o.fd_), created_(o.created_) {
  o.fd_ = -1;
}

RunDirectory::~RunDirectory() {
  if (fd_ >= 0) ::close(fd_);  // releases the flock
}

void RunDirectory::abandon(const std::vector<std::string>& own_files) {
  if (!created_ || fd_ < 0) return;
  for (const auto& f : own_files) {
    std::error_code ec;
    fs::remove(fs::path(dir_) / f, ec);
    fs::remove(fs::path(dir_) / (f + ".tmp"), ec);
  }
  std::error_code ec;
  fs::remove(dir_, ec);  // only succeeds if empty: nothing the user put there is removed
}

double learner_memory_bytes(std::int64_t parameters, std::int64_t sensitivity_rows) {
  const double k = static_cast<double>(parameters);
  return 8.0 * k * (kDenseMatricesPerUpdate * k + static_cast<double>(sensitivity_rows));
}

double memory_available_bytes() {
  if (const char* env = std::getenv("HYGIPO_MEMORY_LIMIT_BYTES")) return std::strtod(env, nullptr);
  const long pages = ::sysconf(_SC_PHYS_PAGES), page = ::sysconf(_SC_PAGE_SIZE);
  if (pages <= 0 || page <= 0) return 0;
  return static_cast<double>(pages) * static_cast<double>(page);
}

void check_learner_fits_memory(std::int64_t parameters, std::int64_t sensitivity_rows,
                               const std::vector<int>& hidden_layers) {
  const double available = memory_available_bytes();
  if (available <= 0) return;  // unknown: do not guess
  const double need = learner_memory_bytes(parameters, sensitivity_rows);
  if (need <= available) return;
  std::string layers;
  for (int w : hidden_layers) layers += (layers.empty() ? "" : ",") + std::to_string(w);
  char buf[160];
  std::snprintf(buf, sizeof buf, "%lld parameters need about %.3g GB for the learner (%d "
                "%lld x %lld matrices and %lld sensitivity rows), more than the %.3g GB of memory",
                static_cast<long long>(parameters), need / 1e9, kDenseMatricesPerUpdate,
                static_cast<long long>(parameters), static_cast<long long>(parameters),
                static_cast<long long>(sensitivity_rows), available / 1e9);
  throw InputError("policy.hidden_layers [" + layers + "]: the network is too large: " + buf +
                   " (use smaller hidden layers)");
}

std::string shell_quote(const std::string& s) {
  bool safe = !s.empty();
  for (char c : s)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || std::strchr("_./-+:=@%,", c))) safe = false;
  if (safe) return s;
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

namespace {
// Two message buffers: the main thread fills the one not published, then publishes it, so the
// handler always reads a complete message.
constexpr size_t kMessageCapacity = 4096;
char g_messages[2][kMessageCapacity];
size_t g_lengths[2] = {0, 0};
std::atomic<int> g_published{-1};
static_assert(std::atomic<int>::is_always_lock_free);

extern "C" void on_interrupt(int sig) {
  static const char kInt[] = "\nhygipo: interrupted (SIGINT) ";
  static const char kTerm[] = "\nhygipo: terminated (SIGTERM) ";
  if (sig == SIGINT) {
    (void)!::write(2, kInt, sizeof kInt - 1);
  } else {
    (void)!::write(2, kTerm, sizeof kTerm - 1);
  }
  static const char kEarly[] = "before the run started\n";
  const int i = g_published.load();
  if (i >= 0) {
    (void)!::write(2, g_messages[i], g_lengths[i]);
  } else {
    (void)!::write(2, kEarly, sizeof kEarly - 1);
  }
  ::_exit(128 + sig);
}
}  // namespace

void set_interrupt_message(const std::string& message) {
  const int next = g_published.load() == 0 ? 1 : 0;
  const std::string line = message + "\n";
  const size_t n = std::min(line.size(), kMessageCapacity);
  std::memcpy(g_messages[next], line.data(), n);
  g_lengths[next] = n;
  g_published.store(next);
}

void install_interrupt_handlers() {
  struct sigaction sa {};
  sa.sa_handler = on_interrupt;
  sigemptyset(&sa.sa_mask);
  sigaddset(&sa.sa_mask, SIGINT);
  sigaddset(&sa.sa_mask, SIGTERM);
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
}

void remove_interrupt_handlers() {
  signal(SIGINT, SIG_DFL);
  signal(SIGTERM, SIG_DFL);
  g_published.store(-1);
}

}  // namespace hygipo::app
