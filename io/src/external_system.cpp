#include "hygipo/external_system.hpp"

#include <fcntl.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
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
}  // namespace

/// The child process and its pipes.
struct ExternalSystem::Process {
  pid_t pid = -1;
  int to_child = -1, from_child = -1;
  std::string buffer;

  ~Process() { stop(); }
  void stop() {
    if (to_child >= 0) close(to_child);
    if (from_child >= 0) close(from_child);
    to_child = from_child = -1;
    if (pid > 0) {
      kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
    }
    pid = -1;
  }
  /// Starts argv; throws std::runtime_error with the reason.
  void start(const std::vector<std::string>& argv) {
    int in[2], out[2];
    if (pipe(in) != 0 || pipe(out) != 0) throw std::runtime_error(std::strerror(errno));
    pid = fork();
    if (pid < 0) throw std::runtime_error(std::strerror(errno));
    if (pid == 0) {
      dup2(in[0], 0);
      dup2(out[1], 1);
      close(in[0]);
      close(in[1]);
      close(out[0]);
      close(out[1]);
      std::vector<char*> args;
      for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
      args.push_back(nullptr);
      execvp(args[0], args.data());
      std::fprintf(stderr, "hygipo: cannot start %s: %s\n", args[0], std::strerror(errno));
      _exit(127);
    }
    close(in[0]);
    close(out[1]);
    to_child = in[1];
    from_child = out[0];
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
        int status = 0;
        const bool exited = pid > 0 && waitpid(pid, &status, WNOHANG) == pid;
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
                               int state_dim, int input_dim, nlohmann::json request_extras)
    : command_(std::move(command)),
      timeout_(timeout_seconds),
      policy_document_(std::move(policy_document)),
      n_(state_dim),
      m_(input_dim),
      request_extras_(std::move(request_extras)) {
  if (!request_extras_.is_object()) throw std::invalid_argument("request_extras must be an object");
  if (command_.empty()) throw InputError("real.command must name the process to run");
  if (!(timeout_ > 0)) throw InputError("real.timeout_seconds must be > 0");
}

ExternalSystem::~ExternalSystem() = default;

Trajectory ExternalSystem::rollout(const Policy& policy, const Vector& theta, const Vector& x0,
                                   const Vector& ref, int horizon) const {
  return rollout_seeded(policy, theta, x0, ref, horizon, 0);
}

Trajectory ExternalSystem::rollout_seeded(const Policy&, const Vector& theta, const Vector& x0,
                                          const Vector& ref, int horizon,
                                          std::uint64_t seed) const {
  std::lock_guard<std::mutex> lock(mutex_);
  Trajectory tr;
  tr.reference = ref;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  tr.states = Matrix::Constant(n_, horizon + 1, nan);
  tr.inputs = Matrix::Constant(m_, horizon, nan);
  const long long id = next_id_++;
  auto fail = [&](const std::string& why) {
    tr.failure = why;
    std::cerr << "hygipo: real system (" << command_[0] << "): rollout " << id
              << " not used: " << why << "\n";
    if (process_) process_->stop();
    process_.reset();
    return tr;
  };
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(timeout_));
  try {
    if (!process_) {
      process_ = std::make_unique<Process>();
      process_->start(command_);
    }
  } catch (const std::exception& e) {
    return fail(std::string("cannot start the process: ") + e.what());
  }
  nlohmann::json req = {{"protocol", kProtocol},
                        {"version", kVersion},
                        {"id", id},
                        {"policy", policy_document_(theta)},
                        {"start_state", std::vector<double>(x0.data(), x0.data() + x0.size())},
                        {"reference", std::vector<double>(ref.data(), ref.data() + ref.size())},
                        {"horizon", horizon},
                        {"seed", seed}};
  for (const auto& [key, value] : request_extras_.items()) req[key] = value;
  if (!process_->write_all(req.dump() + "\n")) return fail("the process is not reading (crashed?)");
  std::string why;
  const std::string line = process_->read_line(deadline, why);
  if (!why.empty()) return fail(why);
  nlohmann::json rep = nlohmann::json::parse(line, nullptr, false);
  if (rep.is_discarded() || !rep.is_object()) return fail("reply is not a JSON object");
  if (rep.value("protocol", "") != kProtocol || !rep.contains("version") ||
      rep["version"] != kVersion)
    return fail("reply is not protocol hygipo-rollout version 1");
  if (!rep.contains("id") || rep["id"] != id) return fail("reply id does not match the request");
  if (rep.contains("error")) return fail("process reported: " + rep["error"].dump());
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
