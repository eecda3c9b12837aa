#include "hygipo/external_system.hpp"

#include <fcntl.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <iostream>
#include <limits>

namespace hygipo {

namespace {
/// write(2) to a pipe whose reader may have died, without touching process-wide signal state:
/// SIGPIPE is blocked in this thread for the call, and one the call raised is consumed before
/// the mask is restored, so a dead child yields EPIPE instead of killing the learner.
ssize_t write_without_sigpipe(int fd, const char* data, size_t size) {
  sigset_t pipe_signal, old_mask, pending;
  sigemptyset(&pipe_signal);
  sigaddset(&pipe_signal, SIGPIPE);
  pthread_sigmask(SIG_BLOCK, &pipe_signal, &old_mask);
  sigpending(&pending);
  const bool already_pending = sigismember(&pending, SIGPIPE) == 1;
  const ssize_t k = write(fd, data, size);
  const int error = errno;
  if (k < 0 && error == EPIPE && !already_pending) {
    const timespec no_wait{0, 0};
    while (sigtimedwait(&pipe_signal, nullptr, &no_wait) < 0 && errno == EINTR) {
    }
  }
  pthread_sigmask(SIG_SETMASK, &old_mask, nullptr);
  errno = error;
  return k;
}
}  // namespace

namespace {
constexpr const char* kProtocol = "hygipo-rollout";
constexpr int kVersion = 1;
constexpr size_t kMaxLine = size_t(256) << 20;  // a reply larger than this is garbage
constexpr size_t kShownLine = 160;              // bytes of a bad reply quoted in the log

using Clock = std::chrono::steady_clock;
Clock::time_point after_seconds(double s) {
  return Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

/// A line of the process's output as a quoted JSON string, cut to kShownLine bytes.
std::string quoted(const std::string& line) {
  std::string shown = line.substr(0, kShownLine);
  std::string q = nlohmann::json(shown).dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  if (line.size() > kShownLine) q += "… (" + std::to_string(line.size()) + " bytes)";
  return q;
}

}  // namespace

const SettingTable<ExternalProcessOptions>& external_process_fields() {
  using S = ExternalProcessOptions;
  static const SettingTable<S> t = {
      {"startup_timeout_seconds", "s", "extra wait for the first reply after an external process (re)starts",
       +[](S& s) -> double& { return s.startup_timeout_seconds; }, Range{0.0, 1e9}},
      {"working_directory", "", "directory the external process starts in (\"\": the learner's)",
       +[](S& s) -> std::string& { return s.working_directory; }},
      {"max_restarts", "", "restarts of an external process in a row without a good reply; the next failure stops the run",
       +[](S& s) -> int& { return s.max_restarts; }, Range{0, 1000}},
      {"shutdown_seconds", "s", "wait for an external process to exit after the shutdown request, and again after SIGTERM",
       +[](S& s) -> double& { return s.shutdown_seconds; }, Range{0.0, 3600.0}},
      {"processes", "", "external processes used in parallel (min(processes, --threads) rollouts at a time)",
       +[](S& s) -> int& { return s.processes; }, Range{1, 256}},
  };
  return t;
}

/// The child process and its pipes.
struct ExternalSystem::Process {
  pid_t pid = -1;
  int to_child = -1, from_child = -1;
  std::string buffer;

  ~Process() { stop(0); }

  /// The shutdown request, then EOF on the process's stdin (docs/protocol.md, "Shutdown").
  void request_shutdown() {
    if (to_child < 0) return;
    if (pid > 0)
      write_all(nlohmann::json{{"protocol", kProtocol}, {"version", kVersion}, {"type", "shutdown"}}.dump() + "\n");
    close(to_child);
    to_child = -1;
  }
  /// Reaps the process if it has exited; true when it is gone.
  bool reap() {
    if (pid <= 0) return true;
    int status = 0;
    const pid_t r = waitpid(pid, &status, WNOHANG);
    if (r == pid || (r < 0 && errno == ECHILD)) pid = -1;
    return pid <= 0;
  }
  /// Waits until the process exits or `deadline`, reading and dropping what it still prints
  /// (a process blocked on a full stdout pipe could not exit).
  bool wait_exit(Clock::time_point deadline) {
    while (!reap()) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
      if (left <= 0) return false;
      const int wait_ms = static_cast<int>(std::min<long long>(left, 10));
      if (from_child >= 0) {
        pollfd p{from_child, POLLIN, 0};
        if (poll(&p, 1, wait_ms) > 0) {
          char chunk[1 << 12];
          const ssize_t k = read(from_child, chunk, sizeof chunk);
          if (k == 0 || (k < 0 && errno != EAGAIN && errno != EINTR)) {
            close(from_child);
            from_child = -1;
          }
        }
      } else {
        poll(nullptr, 0, wait_ms);
      }
    }
    return true;
  }
  void signal_if_running(int sig) {
    if (!reap()) kill(pid, sig);
  }
  /// Closes the pipes and reaps the process (SIGKILL if it is still running).
  void finish() {
    if (to_child >= 0) close(to_child);
    if (from_child >= 0) close(from_child);
    to_child = from_child = -1;
    if (pid > 0) {
      kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
    }
    pid = -1;
  }
  /// Shutdown request, `grace` s, SIGTERM, `grace` s, SIGKILL.
  void stop(double grace) {
    request_shutdown();
    if (!wait_exit(after_seconds(grace))) {
      signal_if_running(SIGTERM);
      wait_exit(after_seconds(grace));
    }
    finish();
  }
  /// Starts argv in `directory` ("": the current one); throws std::runtime_error with the
  /// reason (the child reports a failed chdir or exec through a close-on-exec pipe).
  void start(const std::vector<std::string>& argv, const std::string& directory) {
    // Built before fork: the child of a multithreaded process must not allocate.
    std::vector<char*> args;
    for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
    args.push_back(nullptr);
    // Close-on-exec, so that processes started for other slots do not hold these pipes open
    // (a process must see EOF when its own learner end closes).
    int in[2], out[2], report[2];
    if (pipe2(in, O_CLOEXEC) != 0) throw std::runtime_error(std::strerror(errno));
    if (pipe2(out, O_CLOEXEC) != 0) {
      const int e = errno;
      close(in[0]), close(in[1]);
      throw std::runtime_error(std::strerror(e));
    }
    if (pipe2(report, O_CLOEXEC) != 0) {
      const int e = errno;
      close(in[0]), close(in[1]), close(out[0]), close(out[1]);
      throw std::runtime_error(std::strerror(e));
    }
    pid = fork();
    if (pid < 0) {
      const int e = errno;
      for (int fd : {in[0], in[1], out[0], out[1], report[0], report[1]}) close(fd);
      throw std::runtime_error(std::strerror(e));
    }
    if (pid == 0) {
      dup2(in[0], 0);
      dup2(out[1], 1);
      if (!directory.empty() && chdir(directory.c_str()) != 0) {
        const char* e = std::strerror(errno);
        for (const char* part : {"cannot enter real.working_directory ", directory.c_str(), ": ", e})
          if (write(report[1], part, std::strlen(part)) < 0) break;
        _exit(127);
      }
      execvp(args[0], args.data());
      const char* e = std::strerror(errno);
      for (const char* part : {"cannot run ", static_cast<const char*>(args[0]), ": ", e})
        if (write(report[1], part, std::strlen(part)) < 0) break;
      _exit(127);
    }
    close(in[0]);
    close(out[1]);
    close(report[1]);
    to_child = in[1];
    from_child = out[0];
    std::string why;
    char chunk[512];
    ssize_t k;
    while ((k = read(report[0], chunk, sizeof chunk)) != 0) {
      if (k < 0 && errno == EINTR) continue;
      if (k < 0) break;
      why.append(chunk, static_cast<size_t>(k));
    }
    close(report[0]);
    if (!why.empty()) {
      finish();
      throw std::runtime_error(why);
    }
    fcntl(from_child, F_SETFL, fcntl(from_child, F_GETFL) | O_NONBLOCK);
  }
  /// Writes all of `s`; false if the process is gone.
  bool write_all(const std::string& s) {
    size_t done = 0;
    while (done < s.size()) {
      const ssize_t k = write_without_sigpipe(to_child, s.data() + done, s.size() - done);
      if (k < 0 && errno == EINTR) continue;
      if (k <= 0) return false;
      done += static_cast<size_t>(k);
    }
    return true;
  }
  /// Reads one line within the deadline. Returns "" with `why` set on EOF, timeout or overflow.
  std::string read_line(std::chrono::steady_clock::time_point deadline, std::string& why) {
    while (true) {
      const size_t nl = buffer.find('\n');
      if (nl != std::string::npos) {
        std::string line = buffer.substr(0, nl);
        buffer.erase(0, nl + 1);
        return line;
      }
      if (buffer.size() > kMaxLine) {
        why = "reply longer than " + std::to_string(kMaxLine) + " bytes";
        return "";
      }
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
                            deadline - std::chrono::steady_clock::now())
                            .count();
      if (left <= 0) {
        why = "no reply within the timeout (process hung?)";
        return "";
      }
      pollfd p{from_child, POLLIN, 0};
      const int r = poll(&p, 1, static_cast<int>(std::min<long long>(left, 1 << 30)));
      if (r < 0 && errno == EINTR) continue;
      if (r <= 0) continue;
      char chunk[1 << 16];
      const ssize_t k = read(from_child, chunk, sizeof chunk);
      if (k < 0 && (errno == EAGAIN || errno == EINTR)) continue;
      if (k <= 0) {
        // EOF: the process usually is exiting; give it 200 ms to report its status.
        int status = 0;
        bool exited = false;
        for (int i = 0; i < 20 && pid > 0 && !exited; ++i) {
          exited = waitpid(pid, &status, WNOHANG) == pid;
          if (!exited) poll(nullptr, 0, 10);
        }
        if (exited) pid = -1;
        why = exited && WIFEXITED(status)
                  ? "process exited with code " + std::to_string(WEXITSTATUS(status))
              : exited && WIFSIGNALED(status)
                  ? "process killed by signal " + std::to_string(WTERMSIG(status))
                  : "process closed its output";
        return "";
      }
      buffer.append(chunk, static_cast<size_t>(k));
    }
  }
};

ExternalSystem::ExternalSystem(std::vector<std::string> command, double timeout_seconds,
                               std::function<nlohmann::json(const Vector&)> policy_document,
                               int state_dim, int input_dim, nlohmann::json request_extras,
                               ExternalProcessOptions options)
    : command_(std::move(command)),
      timeout_(timeout_seconds),
      policy_document_(std::move(policy_document)),
      n_(state_dim),
      m_(input_dim),
      request_extras_(std::move(request_extras)),
      options_(std::move(options)) {
  if (!request_extras_.is_object()) throw std::invalid_argument("request_extras must be an object");
  if (command_.empty()) throw InputError("real.command must name the process to run");
  if (!(timeout_ > 0)) throw InputError("real.timeout_seconds must be > 0");
  try {
    fields::check(external_process_fields(), options_);
  } catch (const SettingError& e) {
    throw InputError("real." + e.key() + " " + e.rule());
  }
  if (!options_.working_directory.empty()) {
    struct stat st {};
    if (stat(options_.working_directory.c_str(), &st) != 0 || !S_ISDIR(st.st_mode))
      throw InputError("real.working_directory \"" + options_.working_directory +
                       "\" is not a directory; give an existing directory (or \"\" for the learner's)");
  }
  slots_.resize(static_cast<size_t>(options_.processes));
}

ExternalSystem::~ExternalSystem() {
  // All processes get the shutdown request and the grace period at the same time.
  std::vector<Process*> running;
  for (Slot& s : slots_)
    if (s.process) running.push_back(s.process.get());
  for (Process* p : running) p->request_shutdown();
  auto wait_all = [&](Clock::time_point deadline) {
    bool all = true;
    for (Process* p : running) all = p->wait_exit(deadline) && all;
    return all;
  };
  if (!wait_all(after_seconds(options_.shutdown_seconds))) {
    for (Process* p : running) p->signal_if_running(SIGTERM);
    wait_all(after_seconds(options_.shutdown_seconds));
  }
  for (Process* p : running) p->finish();
}

Trajectory ExternalSystem::rollout(const Policy& policy, const Vector& theta, const Vector& x0,
                                   const Vector& ref, int horizon) const {
  return rollout_seeded(policy, theta, x0, ref, horizon, 0);
}

Trajectory ExternalSystem::rollout_seeded(const Policy&, const Vector& theta, const Vector& x0,
                                          const Vector& ref, int horizon,
                                          std::uint64_t seed) const {
  Slot* slot = nullptr;
  long long id = 0;
  {
    std::unique_lock<std::mutex> lock(mutex_);
    slot_free_.wait(lock, [&] {
      for (Slot& s : slots_)
        if (!s.busy) return (slot = &s), true;
      return false;
    });
    slot->busy = true;
    id = next_id_++;
  }
  struct Release {
    const ExternalSystem& self;
    Slot& slot;
    ~Release() {
      {
        std::lock_guard<std::mutex> lock(self.mutex_);
        slot.busy = false;
      }
      self.slot_free_.notify_one();
    }
  } release{*this, *slot};
  return request(*slot, theta, x0, ref, horizon, seed, id);
}

Trajectory ExternalSystem::request(Slot& slot, const Vector& theta, const Vector& x0,
                                   const Vector& ref, int horizon, std::uint64_t seed,
                                   long long id) const {
  Trajectory tr;
  tr.reference = ref;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  tr.states = Matrix::Constant(n_, horizon + 1, nan);
  tr.inputs = Matrix::Constant(m_, horizon, nan);
  // A failure after which the process is stopped; the next request starts a new one.
  auto fail = [&](const std::string& why) {
    tr.failure = why;
    if (slot.process) slot.process->stop(options_.shutdown_seconds);
    slot.process.reset();
    if (++slot.failures_in_a_row > options_.max_restarts)
      throw RealSystemError(
          "real system (" + command_[0] + "): " + std::to_string(slot.failures_in_a_row) +
          " failures in a row with no good reply in between (real.max_restarts = " +
          std::to_string(options_.max_restarts) + " restarts allowed); last: rollout " +
          std::to_string(id) + ": " + why +
          ". Run the command by hand and send it a request line to see what it does "
          "(docs/protocol.md); raise real.max_restarts only for a process that recovers");
    std::cerr << "hygipo: real system (" << command_[0] << "): rollout " << id
              << " not used: " << why << " (process restarted for the next request, "
              << slot.failures_in_a_row << " of real.max_restarts = " << options_.max_restarts << ")\n";
    return tr;
  };
  try {
    if (!slot.process) {
      slot.process = std::make_unique<Process>();
      slot.answered = false;
      slot.process->start(command_, options_.working_directory);
    }
  } catch (const std::exception& e) {
    slot.process.reset();
    return fail(std::string("cannot start the process: ") + e.what());
  }
  // The first reply after a start also covers the start-up (imports, JIT).
  const auto deadline =
      after_seconds(timeout_ + (slot.answered ? 0.0 : options_.startup_timeout_seconds));
  nlohmann::json req = {{"protocol", kProtocol},
                        {"version", kVersion},
                        {"id", id},
                        {"policy", policy_document_(theta)},
                        {"start_state", std::vector<double>(x0.data(), x0.data() + x0.size())},
                        {"reference", std::vector<double>(ref.data(), ref.data() + ref.size())},
                        {"horizon", horizon},
                        {"seed", seed}};
  for (const auto& [key, value] : request_extras_.items()) req[key] = value;
  if (!slot.process->write_all(req.dump() + "\n")) return fail("the process is not reading (crashed?)");
  std::string why;
  const std::string line = slot.process->read_line(deadline, why);
  if (!why.empty()) {
    if (!slot.answered && why.rfind("no reply", 0) == 0)
      why += " (the first reply after a start may take real.timeout_seconds + "
             "real.startup_timeout_seconds)";
    return fail(why);
  }
  nlohmann::json rep = nlohmann::json::parse(line, nullptr, false);
  if (rep.is_discarded() || !rep.is_object())
    return fail("reply is not a JSON object: " + quoted(line) +
                "; the process's stdout must carry protocol lines only: send logs to stderr and "
                "silence libraries that print (docs/protocol.md, \"Keep stdout for the protocol\")");
  if (rep.value("protocol", "") != kProtocol || !rep.contains("version") ||
      rep["version"] != kVersion)
    return fail("reply is not protocol hygipo-rollout version 1: " + quoted(line));
  if (!rep.contains("id") || rep["id"] != id)
    return fail("reply id " + (rep.contains("id") ? rep["id"].dump() : std::string("(none)")) +
                " does not match the request's " + std::to_string(id));
  // A well-formed reply: the process is alive and speaks the protocol.
  slot.answered = true;
  slot.failures_in_a_row = 0;
  if (rep.contains("error")) {
    // The process refused or could not fly this request; it keeps running.
    tr.failure = "process reported: " + rep["error"].dump();
    std::cerr << "hygipo: real system (" << command_[0] << "): rollout " << id
              << " not used: " << tr.failure << "\n";
    return tr;
  }
  auto matrix = [&](const char* key, Index rows, Index cols, Matrix& out) -> bool {
    if (!rep.contains(key) || !rep[key].is_array() || static_cast<Index>(rep[key].size()) != cols)
      return false;
    for (Index t = 0; t < cols; ++t) {
      const auto& r = rep[key][t];
      if (!r.is_array() || static_cast<Index>(r.size()) != rows) return false;
      for (Index i = 0; i < rows; ++i) {
        if (r[i].is_null()) {  // a diverged rollout's non-finite values
          out(i, t) = std::numeric_limits<double>::quiet_NaN();
          continue;
        }
        if (!r[i].is_number()) return false;
        out(i, t) = r[i].get<double>();
      }
    }
    return true;
  };
  if (!matrix("states", n_, horizon + 1, tr.states))
    return fail("\"states\" must be " + std::to_string(horizon + 1) + " arrays of " +
                std::to_string(n_) + " numbers");
  if (!matrix("inputs", m_, horizon, tr.inputs))
    return fail("\"inputs\" must be " + std::to_string(horizon) + " arrays of " +
                std::to_string(m_) + " numbers");
  return tr;
}

}  // namespace hygipo
