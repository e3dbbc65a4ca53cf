// The C side of handtree-c10d: libtorch's own distributed engine (c10d's TCPStore for the
// rendezvous, ProcessGroupGloo for CPU tensors, ProcessGroupNCCL through a separately built
// library for CUDA tensors) behind a few extern "C" functions. Every function catches what
// libtorch throws and hands the message back in `err`, so no C++ exception crosses into Rust.
//
// A tensor argument is tch's `C_tensor*`, which is a `torch::Tensor*` on this side.

#include <chrono>
#include <cstdint>
#include <cstring>
#include <exception>
#include <string>
#include <vector>

#include <c10/util/Exception.h>
#include <torch/csrc/distributed/c10d/Backend.hpp>
#include <torch/csrc/distributed/c10d/PrefixStore.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#ifndef HANDTREE_NO_GLOO
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#endif
#include <dlfcn.h>
#include <ATen/core/Tensor.h>

namespace {

struct Group {
  // handtree's keys and the process group's, under "handtree/" (the store may be shared: under
  // torchrun it is the agent's).
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::Backend> backend;
};

void put_error(char* err, size_t len, const std::string& message) {
  if (err == nullptr || len == 0) return;
  size_t n = message.size() < len - 1 ? message.size() : len - 1;
  std::memcpy(err, message.data(), n);
  err[n] = '\0';
}

// Runs `f`; on an exception writes its message (without libtorch's C++ backtrace) and returns 1.
template <typename F>
int guarded(char* err, size_t len, F f) {
  try {
    f();
    return 0;
  } catch (const c10::Error& e) {
    put_error(err, len, e.what_without_backtrace());
  } catch (const std::exception& e) {
    put_error(err, len, e.what());
  } catch (...) {
    put_error(err, len, "unknown C++ exception");
  }
  return 1;
}

// The NCCL backend lives in a library of its own (it links libtorch_cuda, which a CPU run
// never loads): `handtree_nccl_backend` from `nccl_library`.
using NcclFactory = c10d::Backend* (*)(const c10::intrusive_ptr<c10d::Store>*, int, int, int64_t,
                                       char*, size_t);

}  // namespace

extern "C" {

// Rendezvous at host:port (rank 0 serves the store, unless `server` is 0: torchrun's agent
// serves it, TORCHELASTIC_USE_AGENT_STORE) and creates the process group: Gloo when
// `nccl_library` is null, else NCCL from that library. `iface` (may be null or empty) names the
// network interface Gloo binds; otherwise it binds the address `host` resolves to when rank 0
// is on loopback, and this machine's hostname when not. Returns null and fills `err` on failure.
void* handtree_c10d_init(const char* host, int port, int rank, int world, int server, int64_t timeout_ms,
                         const char* iface, const char* nccl_library, char* err, size_t err_len) {
  Group* group = nullptr;
  int failed = guarded(err, err_len, [&] {
    c10d::TCPStoreOptions o;
    o.port = static_cast<std::uint16_t>(port);
    o.isServer = rank == 0 && server != 0;
    o.numWorkers = static_cast<std::size_t>(world);
    o.waitWorkers = true;
    o.timeout = std::chrono::milliseconds(timeout_ms);
    c10::intrusive_ptr<c10d::Store> store =
        c10::make_intrusive<c10d::PrefixStore>("handtree", c10::make_intrusive<c10d::TCPStore>(std::string(host), o));
    c10::intrusive_ptr<c10d::Backend> backend;
    if (nccl_library != nullptr && nccl_library[0] != '\0') {
      void* lib = dlopen(nccl_library, RTLD_NOW | RTLD_GLOBAL);
      if (lib == nullptr) throw std::runtime_error(std::string("cannot load ") + nccl_library + ": " + dlerror());
      auto factory = reinterpret_cast<NcclFactory>(dlsym(lib, "handtree_nccl_backend"));
      if (factory == nullptr) throw std::runtime_error(std::string(nccl_library) + " lacks handtree_nccl_backend");
      char nccl_err[1024] = {0};
      c10d::Backend* raw = factory(&store, rank, world, timeout_ms, nccl_err, sizeof nccl_err);
      if (raw == nullptr) throw std::runtime_error(nccl_err);
      backend = c10::intrusive_ptr<c10d::Backend>::reclaim(raw);
    } else {
#ifdef HANDTREE_NO_GLOO
      throw std::runtime_error(
          "this binary was built without gloo's headers, so it has no CPU data parallelism: run "
          "scripts/setup-torch.sh (it fetches them) and rebuild");
#else
      auto opts = c10d::ProcessGroupGloo::Options::create(std::chrono::milliseconds(timeout_ms));
      std::string h(host);
      if (iface != nullptr && iface[0] != '\0') {
        opts->devices.push_back(c10d::ProcessGroupGloo::createDeviceForInterface(iface));
      } else if (h == "127.0.0.1" || h == "localhost" || h == "::1") {
        opts->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname(h));
      } else {
        opts->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
      }
      opts->threads = 1;
      backend = c10::make_intrusive<c10d::ProcessGroupGloo>(store, rank, world, opts);
#endif
    }
    group = new Group{store, backend};
  });
  return failed ? nullptr : group;
}

// Sums `tensor` over all ranks, in place (every rank ends with the sum).
int handtree_c10d_allreduce_sum(void* group, void* tensor, char* err, size_t err_len) {
  return guarded(err, err_len, [&] {
    auto* g = static_cast<Group*>(group);
    std::vector<at::Tensor> v{*static_cast<at::Tensor*>(tensor)};
    c10d::AllreduceOptions opts;
    opts.reduceOp = c10d::ReduceOp::SUM;
    g->backend->allreduce(v, opts)->wait();
  });
}

// Copies rank `root`'s `tensor` into every rank's, in place.
int handtree_c10d_broadcast(void* group, void* tensor, int root, char* err, size_t err_len) {
  return guarded(err, err_len, [&] {
    auto* g = static_cast<Group*>(group);
    std::vector<at::Tensor> v{*static_cast<at::Tensor*>(tensor)};
    c10d::BroadcastOptions opts;
    opts.rootRank = root;
    g->backend->broadcast(v, opts)->wait();
  });
}

// Waits until every rank has called it.
int handtree_c10d_barrier(void* group, char* err, size_t err_len) {
  return guarded(err, err_len, [&] {
    auto* g = static_cast<Group*>(group);
    g->backend->barrier()->wait();
  });
}

// Adds `delta` to the store's counter `key` and writes its new value (delta 0 reads it).
int handtree_c10d_store_add(void* group, const char* key, int64_t delta, int64_t* value, char* err,
                            size_t err_len) {
  return guarded(err, err_len, [&] {
    auto* g = static_cast<Group*>(group);
    *value = g->store->add(std::string(key), delta);
  });
}

// Sets the timeout of the store's and the process group's operations.
int handtree_c10d_set_timeout(void* group, int64_t timeout_ms, char* err, size_t err_len) {
  return guarded(err, err_len, [&] {
    auto* g = static_cast<Group*>(group);
    g->store->setTimeout(std::chrono::milliseconds(timeout_ms));
    g->backend->setTimeout(std::chrono::milliseconds(timeout_ms));
  });
}

// Releases the process group and this rank's connection to the store.
void handtree_c10d_free(void* group) {
  try {
    delete static_cast<Group*>(group);
  } catch (...) {
  }
}

}  // extern "C"
