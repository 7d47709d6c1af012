// Flight-computer check of an exported ASTER policy (the paper flies it through LibTorch at 100 Hz).
//
//   aster_policy_check POLICY.ts OBSERVATIONS.f32 ACTIONS.f32 [--tol 1e-5] [--bench N]
//
// Loads the TorchScript module written by `aster-jax export`, runs it on the recorded
// observations (float32 little-endian, row-major [N, D], D = 37, or 38 for a policy trained with
// env.obs_height: D is the observation floats over N = action floats / 4; physical units, see policy.json)
// one at a time (as in the control loop) and as one batch, compares with the JAX policy's
// actions ([N, 4]), checks that a wrong-size observation is refused, and times one-observation
// inference on one thread. Prints one JSON line; exit status 0 iff every |error| <= tol.
#include <ATen/Parallel.h>
#include <torch/script.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <stdexcept>
#include <string>
#include <vector>

namespace {

constexpr int64_t kAct = 4;

std::vector<float> read_f32(const std::string& path) {
  std::ifstream f(path, std::ios::binary | std::ios::ate);
  if (!f) throw std::runtime_error("cannot open " + path);
  const std::streamsize bytes = f.tellg();
  if (bytes % 4 != 0) throw std::runtime_error(path + ": size is not a multiple of 4 bytes");
  std::vector<float> data(static_cast<size_t>(bytes / 4));
  f.seekg(0);
  f.read(reinterpret_cast<char*>(data.data()), bytes);  // little-endian host assumed (x86, ARM)
  return data;
}

// The last line of `text` that contains `needle` (TorchScript errors end with the Python-level message).
std::string last_line_with(const std::string& text, const std::string& needle) {
  size_t pos = text.rfind(needle);
  if (pos == std::string::npos) return text.substr(0, text.find('\n'));
  size_t begin = text.rfind('\n', pos);
  begin = begin == std::string::npos ? 0 : begin + 1;
  size_t end = text.find('\n', pos);
  return text.substr(begin, end == std::string::npos ? std::string::npos : end - begin);
}

double percentile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  size_t i = static_cast<size_t>(q * static_cast<double>(v.size() - 1) + 0.5);
  return v[std::min(i, v.size() - 1)];
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 4) {
    std::cerr << "usage: " << argv[0] << " POLICY.ts OBSERVATIONS.f32 ACTIONS.f32 [--tol 1e-5] [--bench N]\n";
    return 2;
  }
  double tol = 1e-5;
  int bench = 5000;
  for (int i = 4; i + 1 < argc; i += 2) {
    std::string flag = argv[i];
    if (flag == "--tol") tol = std::atof(argv[i + 1]);
    else if (flag == "--bench") bench = std::atoi(argv[i + 1]);
    else { std::cerr << "error: unknown option " << flag << "\n"; return 2; }
  }
  at::set_num_threads(1);  // one core, as on the flight computer's control thread

  torch::jit::script::Module module;
  torch::jit::ExtraFilesMap extra{{"aster_policy.json", ""}};
  try {
    module = torch::jit::load(argv[1], c10::nullopt, extra);
  } catch (const c10::Error& e) {
    std::cerr << "error: cannot load " << argv[1] << ": " << e.what_without_backtrace() << "\n";
    return 2;
  }
  module.eval();

  std::vector<float> obs, act;
  try {
    obs = read_f32(argv[2]);
    act = read_f32(argv[3]);
  } catch (const std::exception& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 2;
  }
  const int64_t n = static_cast<int64_t>(act.size()) / kAct;
  const int64_t obs_size = n > 0 ? static_cast<int64_t>(obs.size()) / n : 0;
  if (n == 0 || static_cast<int64_t>(act.size()) != n * kAct || static_cast<int64_t>(obs.size()) != n * obs_size ||
      (obs_size != 37 && obs_size != 38)) {
    std::cerr << "error: " << obs.size() << " observation floats and " << act.size()
              << " action floats are not N x 37 (or N x 38) and N x 4\n";
    return 2;
  }

  c10::InferenceMode guard;
  torch::Tensor inputs = torch::from_blob(obs.data(), {n, obs_size}, torch::kFloat32);
  torch::Tensor expected = torch::from_blob(act.data(), {n, kAct}, torch::kFloat32);

  // One observation at a time, as in the 100 Hz loop.
  double err_single = 0.0;
  for (int64_t i = 0; i < n; ++i) {
    torch::Tensor a = module.forward({inputs[i]}).toTensor();
    err_single = std::max(err_single, (a - expected[i]).abs().max().item<double>());
  }
  // The whole file as one batch.
  torch::Tensor batch = module.forward({inputs}).toTensor();
  double err_batch = (batch - expected).abs().max().item<double>();

  // command(action) -> [T_cmd N, omega_cmd rad/s]; a hover-ish action maps to T_max / 2.
  torch::Tensor cmd = module.get_method("command")({torch::zeros({kAct})}).toTensor();

  // A wrong-size observation must be refused with a clear message.
  std::string refusal = "NOT REFUSED";
  try {
    module.forward({torch::zeros({obs_size - 1})});
  } catch (const std::exception& e) {  // torch::jit::JITException (a std::runtime_error)
    refusal = last_line_with(e.what(), "observation must have");
  }
  bool refused = refusal.find("observation must have") != std::string::npos;

  // Latency of one observation (the control loop's budget: 10 ms).
  std::vector<double> us;
  us.reserve(static_cast<size_t>(bench));
  torch::Tensor one = inputs[0].clone();
  for (int i = 0; i < 200; ++i) module.forward({one});
  for (int i = 0; i < bench; ++i) {
    auto t0 = std::chrono::steady_clock::now();
    torch::Tensor a = module.forward({one}).toTensor();
    volatile float sink = a.data_ptr<float>()[0];
    (void)sink;
    auto t1 = std::chrono::steady_clock::now();
    us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
  }
  double mean = 0.0;
  for (double v : us) mean += v;
  mean /= static_cast<double>(us.size());

  bool ok = err_single <= tol && err_batch <= tol && refused;
  std::string refusal_json;
  for (char c : refusal) refusal_json += (c == '"' || c == '\\') ? std::string("\\") + c : std::string(1, c);
  std::printf(
      "{\"ok\": %s, \"samples\": %lld, \"observation_size\": %lld, \"tol\": %.1e, \"max_abs_err_single\": %.3e, \"max_abs_err_batch\": %.3e, "
      "\"command_at_zero_action\": [%.6f, %.6f, %.6f, %.6f], \"wrong_size_refused\": %s, \"refusal\": \"%s\", "
      "\"sidecar_bytes\": %zu, \"latency_us\": {\"runs\": %d, \"median\": %.2f, \"p99\": %.2f, \"max\": %.2f, "
      "\"mean\": %.2f}, \"threads\": %d}\n",
      ok ? "true" : "false", static_cast<long long>(n), static_cast<long long>(obs_size), tol, err_single, err_batch, cmd[0].item<double>(),
      cmd[1].item<double>(), cmd[2].item<double>(), cmd[3].item<double>(), refused ? "true" : "false",
      refusal_json.c_str(), extra["aster_policy.json"].size(), bench, percentile(us, 0.5), percentile(us, 0.99),
      *std::max_element(us.begin(), us.end()), mean, at::get_num_threads());
  return ok ? 0 : 1;
}
