// libhandtree_nccl.so: creates c10d's NCCL process group for the shim (c10d_shim.cpp), which
// opens this library only for a run on CUDA, after libtorch_cuda is loaded.
#include <chrono>
#include <cstdint>
#include <cstring>
#include <exception>
#include <string>

#include <c10/util/Exception.h>
#include <torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp>

extern "C" c10d::Backend* handtree_nccl_backend(const c10::intrusive_ptr<c10d::Store>* store, int rank,
                                                int world, int64_t timeout_ms, char* err, size_t len) {
  std::string message;
  try {
    auto opts = c10d::ProcessGroupNCCL::Options::create();
    opts->timeout = std::chrono::milliseconds(timeout_ms);
    auto group = c10::make_intrusive<c10d::ProcessGroupNCCL>(*store, rank, world, opts);
    c10::intrusive_ptr<c10d::Backend> backend = group;
    return backend.release();
  } catch (const c10::Error& e) {
    message = e.what_without_backtrace();
  } catch (const std::exception& e) {
    message = e.what();
  }
  if (err != nullptr && len > 0) {
    size_t n = message.size() < len - 1 ? message.size() : len - 1;
    std::memcpy(err, message.data(), n);
    err[n] = '\0';
  }
  return nullptr;
}
