//! Data parallelism on libtorch's own distributed engine, c10d, as PyTorch's
//! DistributedDataParallel uses it: a `TCPStore` on rank 0 for the rendezvous, `ProcessGroupGloo`
//! for CPU tensors and `ProcessGroupNCCL` for CUDA tensors. tch binds none of it, so a small C++
//! shim (cpp/c10d_shim.cpp) calls it and this crate wraps the shim safely.
//!
//! The ranks find each other from torchrun's environment ([`WorldEnv`]); a [`ProcessGroup`]
//! offers the collectives training needs (all-reduce, broadcast, barrier) and a store counter
//! per rank, which names a rank that died or hung when a collective fails
//! ([`ProcessGroup::diagnose`]). [`Coalesced`] moves many tensors (a model's gradients or
//! parameters) through one flat buffer: one collective per step, not one per tensor.

use std::ffi::{CStr, CString, c_char, c_int, c_void};
use std::time::Duration;

use tch::{Device, Kind, Tensor};

unsafe extern "C" {
    fn handtree_c10d_init(
        host: *const c_char,
        port: c_int,
        rank: c_int,
        world: c_int,
        server: c_int,
        timeout_ms: i64,
        iface: *const c_char,
        nccl_library: *const c_char,
        err: *mut c_char,
        err_len: usize,
    ) -> *mut c_void;
    fn handtree_c10d_allreduce_sum(
        group: *mut c_void,
        tensor: *mut c_void,
        err: *mut c_char,
        len: usize,
    ) -> c_int;
    fn handtree_c10d_broadcast(
        group: *mut c_void,
        tensor: *mut c_void,
        root: c_int,
        err: *mut c_char,
        len: usize,
    ) -> c_int;
    fn handtree_c10d_barrier(group: *mut c_void, err: *mut c_char, len: usize) -> c_int;
    fn handtree_c10d_store_add(
        group: *mut c_void,
        key: *const c_char,
        delta: i64,
        value: *mut i64,
        err: *mut c_char,
        len: usize,
    ) -> c_int;
    fn handtree_c10d_set_timeout(group: *mut c_void, timeout_ms: i64, err: *mut c_char, len: usize) -> c_int;
    fn handtree_c10d_free(group: *mut c_void);
}

/// Whether this build has Gloo (CPU data parallelism): false where gloo's headers were missing
/// at build time.
pub const HAS_GLOO: bool = cfg!(handtree_gloo);

/// The NCCL backend library built beside this crate (empty where the CUDA headers were missing).
const NCCL_LIBRARY: &str = match option_env!("HANDTREE_NCCL_LIBRARY") {
    Some(path) => path,
    None => "",
};

/// Whether this build can create NCCL process groups (for runs on CUDA).
pub fn has_nccl() -> bool {
    !NCCL_LIBRARY.is_empty() && std::path::Path::new(NCCL_LIBRARY).is_file()
}

/// Why a distributed operation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DistError {
    /// A variable of torchrun's environment is missing or malformed.
    #[error("environment variable {var}: {message}")]
    Env { var: &'static str, message: String },
    /// Rank 0 could not listen on the store's port.
    #[error(
        "port {port} on {host} is in use: rank 0 cannot serve the rendezvous store there (choose another with MASTER_PORT)"
    )]
    PortInUse { host: String, port: u16 },
    /// The rendezvous or the process group's creation failed.
    #[error("rank {rank} of {world} could not join the group at {host}:{port}: {message}")]
    Init { host: String, port: u16, rank: usize, world: usize, message: String },
    /// A collective or store operation failed (a peer died, hung past the timeout, ...).
    #[error("{op} failed: {message}")]
    Collective { op: &'static str, message: String },
    /// This build lacks the backend asked for.
    #[error("{0}")]
    Unavailable(String),
}

/// Where this process stands in a job: torchrun's variables `MASTER_ADDR`, `MASTER_PORT`,
/// `WORLD_SIZE`, `RANK` and `LOCAL_RANK`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorldEnv {
    /// Host (name or address) of rank 0, which serves the rendezvous store.
    pub master_addr: String,
    /// The store's TCP port on that host.
    pub master_port: u16,
    /// Processes in the job.
    pub world_size: usize,
    /// This process's rank, 0 .. world_size.
    pub rank: usize,
    /// This process's rank on its machine (its GPU's index on a CUDA run).
    pub local_rank: usize,
    /// Ranks on this machine (`LOCAL_WORLD_SIZE`; unset: all of them when rank 0 is on
    /// loopback, else 1), which share its cores.
    pub local_world_size: usize,
    /// The network interface Gloo binds (`GLOO_SOCKET_IFNAME`, as PyTorch reads it), if set.
    pub interface: Option<String>,
    /// Whether the store at MASTER_ADDR:MASTER_PORT is already served by torchrun's agent
    /// (`TORCHELASTIC_USE_AGENT_STORE=True`), so rank 0 joins it instead of serving it.
    pub agent_store: bool,
}

impl WorldEnv {
    /// The job this process belongs to, read from `var` (std::env::var in use); `None` when
    /// `WORLD_SIZE` is unset (a single process).
    pub fn from_vars(var: impl Fn(&str) -> Option<String>) -> Result<Option<Self>, DistError> {
        let Some(world) = var("WORLD_SIZE") else { return Ok(None) };
        let number = |name: &'static str, text: Option<String>| -> Result<usize, DistError> {
            let text = text.ok_or(DistError::Env { var: name, message: "not set (WORLD_SIZE is)".into() })?;
            text.trim()
                .parse()
                .map_err(|_| DistError::Env { var: name, message: format!("{text:?} is not a number") })
        };
        let world_size = number("WORLD_SIZE", Some(world))?;
        let rank = number("RANK", var("RANK"))?;
        let local_rank = match var("LOCAL_RANK") {
            Some(t) => number("LOCAL_RANK", Some(t))?,
            None => rank,
        };
        let port = number("MASTER_PORT", var("MASTER_PORT").or(Some("29500".into())))?;
        let master_addr = var("MASTER_ADDR").unwrap_or_else(|| "127.0.0.1".into());
        let local_world_size = match var("LOCAL_WORLD_SIZE") {
            Some(t) => number("LOCAL_WORLD_SIZE", Some(t))?.max(1),
            None if is_loopback(&master_addr) => world_size,
            None => 1,
        };
        if world_size == 0 {
            return Err(DistError::Env { var: "WORLD_SIZE", message: "must be at least 1".into() });
        }
        if rank >= world_size {
            return Err(DistError::Env {
                var: "RANK",
                message: format!("{rank} is not below WORLD_SIZE {world_size}"),
            });
        }
        let master_port = u16::try_from(port)
            .ok()
            .filter(|&p| p > 0)
            .ok_or(DistError::Env { var: "MASTER_PORT", message: format!("{port} is not a TCP port") })?;
        Ok(Some(Self {
            master_addr,
            master_port,
            world_size,
            rank,
            local_rank,
            local_world_size,
            interface: var("GLOO_SOCKET_IFNAME").filter(|s| !s.is_empty()),
            agent_store: var("TORCHELASTIC_USE_AGENT_STORE").is_some_and(|v| v == "True"),
        }))
    }

    /// The job of this process's environment.
    pub fn from_env() -> Result<Option<Self>, DistError> {
        Self::from_vars(|name| std::env::var(name).ok())
    }
}

/// Whether `host` names this machine's loopback interface.
pub fn is_loopback(host: &str) -> bool {
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|a| a.is_loopback())
}

/// The collective backend: Gloo for tensors in host memory, NCCL for CUDA tensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Gloo,
    Nccl,
}

impl Backend {
    /// The backend for tensors on `device`.
    pub fn for_device(device: Device) -> Self {
        if device.is_cuda() { Self::Nccl } else { Self::Gloo }
    }
}

const ERR_LEN: usize = 4096;

/// Runs a shim call that reports failure by a non-zero return and a message.
fn call(op: &'static str, f: impl FnOnce(*mut c_char, usize) -> c_int) -> Result<(), DistError> {
    let mut err = vec![0 as c_char; ERR_LEN];
    if f(err.as_mut_ptr(), ERR_LEN) == 0 {
        Ok(())
    } else {
        Err(DistError::Collective { op, message: message(&err) })
    }
}

/// The shim's message, without gloo's leading `[source/file.cc:78] `.
fn message(err: &[c_char]) -> String {
    // SAFETY: the shim always NUL-terminates within the buffer (which starts zeroed).
    let text = unsafe { CStr::from_ptr(err.as_ptr()) }.to_string_lossy().trim().to_string();
    match text.strip_prefix('[').and_then(|t| t.split_once("] ")) {
        Some((source, rest)) if source.contains(".cc:") || source.contains(".cpp:") => rest.to_string(),
        _ => text,
    }
}

fn c_string(text: &str) -> CString {
    CString::new(text.replace('\0', "")).expect("no NUL")
}

/// This process's membership of a job: the store connection and the process group.
pub struct ProcessGroup {
    raw: *mut c_void,
    rank: usize,
    world: usize,
    backend: Backend,
    timeout: Duration,
    /// The value of this rank's step counter in the store.
    marked: std::cell::Cell<i64>,
}

// SAFETY: c10d's stores and process groups are used from one thread at a time here (the
// training loop); moving the handle between threads is what libtorch's own Python bindings do.
unsafe impl Send for ProcessGroup {}

impl ProcessGroup {
    /// Joins the job described by `env` with `backend`: rank 0 serves the store and every rank
    /// waits for all `world_size` to arrive. `timeout` bounds the rendezvous and every later
    /// collective: a rank that dies or hangs makes the others fail within it.
    pub fn init(env: &WorldEnv, backend: Backend, timeout: Duration) -> Result<Self, DistError> {
        let nccl = match backend {
            Backend::Gloo if !HAS_GLOO => {
                return Err(DistError::Unavailable(
                    "this binary was built without gloo's headers, so it has no CPU data parallelism: run \
                     scripts/setup-torch.sh (it fetches them) and rebuild"
                        .into(),
                ));
            }
            Backend::Gloo => String::new(),
            Backend::Nccl if !has_nccl() => {
                return Err(DistError::Unavailable(
                    "this binary was built without the CUDA and NCCL headers, so it has no GPU data \
                     parallelism: run scripts/setup-torch.sh (it installs the header wheels) and rebuild"
                        .into(),
                ));
            }
            Backend::Nccl => NCCL_LIBRARY.to_string(),
        };
        let host = c_string(&env.master_addr);
        let iface = c_string(env.interface.as_deref().unwrap_or(""));
        let nccl = c_string(&nccl);
        let mut err = vec![0 as c_char; ERR_LEN];
        let timeout_ms = timeout.as_millis().min(i64::MAX as u128) as i64;
        // SAFETY: NUL-terminated strings and an error buffer of ERR_LEN bytes, all outliving the call.
        let raw = unsafe {
            handtree_c10d_init(
                host.as_ptr(),
                c_int::from(env.master_port),
                env.rank as c_int,
                env.world_size as c_int,
                c_int::from(!env.agent_store),
                timeout_ms,
                iface.as_ptr(),
                nccl.as_ptr(),
                err.as_mut_ptr(),
                ERR_LEN,
            )
        };
        if raw.is_null() {
            let message = message(&err);
            let (host, port) = (env.master_addr.clone(), env.master_port);
            if env.rank == 0
                && !env.agent_store
                && (message.contains("EADDRINUSE") || message.contains("already in use"))
            {
                return Err(DistError::PortInUse { host, port });
            }
            return Err(DistError::Init { host, port, rank: env.rank, world: env.world_size, message });
        }
        Ok(Self { raw, rank: env.rank, world: env.world_size, backend, timeout, marked: Default::default() })
    }

    /// This process's rank.
    pub fn rank(&self) -> usize {
        self.rank
    }

    /// Processes in the job.
    pub fn world_size(&self) -> usize {
        self.world
    }

    /// The backend the group runs on.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// Sums `tensor` (contiguous, on the group's kind of device) over all ranks, in place.
    pub fn all_reduce_sum(&self, tensor: &Tensor) -> Result<(), DistError> {
        let ptr = tensor.as_ptr() as *mut c_void;
        // SAFETY: `tensor` outlives the call; the shim reads it as a torch::Tensor*.
        call("all-reduce", |e, n| unsafe { handtree_c10d_allreduce_sum(self.raw, ptr, e, n) })
    }

    /// Overwrites every rank's `tensor` with rank `root`'s, in place.
    pub fn broadcast(&self, tensor: &Tensor, root: usize) -> Result<(), DistError> {
        let ptr = tensor.as_ptr() as *mut c_void;
        // SAFETY: as in all_reduce_sum.
        call("broadcast", |e, n| unsafe { handtree_c10d_broadcast(self.raw, ptr, root as c_int, e, n) })
    }

    /// Returns when every rank has called it.
    pub fn barrier(&self) -> Result<(), DistError> {
        // SAFETY: the group is alive while self is.
        call("barrier", |e, n| unsafe { handtree_c10d_barrier(self.raw, e, n) })
    }

    /// Adds `delta` to the store's counter `key` (shared by all ranks); returns its new value.
    pub fn store_add(&self, key: &str, delta: i64) -> Result<i64, DistError> {
        let key = c_string(key);
        let mut value = 0i64;
        // SAFETY: NUL-terminated key, a valid out pointer.
        call("store", |e, n| unsafe {
            handtree_c10d_store_add(self.raw, key.as_ptr(), delta, &mut value, e, n)
        })?;
        Ok(value)
    }

    /// Marks that this rank reached `step` (a store counter per rank, read by [`diagnose`]).
    ///
    /// [`diagnose`]: ProcessGroup::diagnose
    pub fn mark_step(&self, step: usize) -> Result<(), DistError> {
        let key = format!("step/{}", self.rank);
        let delta = step as i64 - self.marked.get();
        self.marked.set(self.store_add(&key, delta)?);
        Ok(())
    }

    /// After a collective failed at `step`: which ranks stopped. Every surviving rank checks in
    /// at the store, waits `grace` for the others, and names those that neither checked in nor
    /// reached `step`; if the store itself is gone, rank 0 (its host) has stopped.
    pub fn diagnose(&self, step: usize, grace: Duration) -> String {
        let _ = self.set_timeout(grace.max(Duration::from_millis(1)));
        let me = format!("alive/{}", self.rank);
        if self.store_add(&me, 1).is_err() {
            return if self.rank == 0 {
                "this rank's own store is unreachable".into()
            } else {
                "rank 0 has stopped (its rendezvous store is unreachable)".into()
            };
        }
        std::thread::sleep(grace);
        let mut stopped = Vec::new();
        for r in (0..self.world).filter(|&r| r != self.rank) {
            let alive = self.store_add(&format!("alive/{r}"), 0).unwrap_or(0) > 0;
            let reached = self.store_add(&format!("step/{r}"), 0).unwrap_or(0);
            if !alive {
                stopped.push(format!("rank {r} (last at step {reached})"));
            }
        }
        if stopped.is_empty() {
            format!("every rank is still running (step {step}); the failure is on the network between them")
        } else {
            format!("{} stopped responding", stopped.join(", "))
        }
    }

    /// The timeout given to [`init`](ProcessGroup::init), which bounds the group's operations.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Changes the timeout of the store's and the collectives' operations (for a phase that
    /// legitimately waits longer, such as rank 0 preparing the run).
    pub fn set_timeout(&self, timeout: Duration) -> Result<(), DistError> {
        let ms = timeout.as_millis().min(i64::MAX as u128) as i64;
        // SAFETY: the group is alive while self is.
        call("set timeout", |e, n| unsafe { handtree_c10d_set_timeout(self.raw, ms, e, n) })
    }
}

impl Drop for ProcessGroup {
    fn drop(&mut self) {
        // SAFETY: raw came from handtree_c10d_init and is freed once.
        unsafe { handtree_c10d_free(self.raw) };
    }
}

/// One flat buffer standing for a list of tensors (a model's parameters or their gradients)
/// and a few numbers travelling with them (a step's loss terms), so that a step's collective
/// is one call. Allocated once; each use copies in and out.
pub struct Coalesced {
    flat: Tensor,
    sizes: Vec<Vec<i64>>,
    offsets: Vec<i64>,
    /// Where the extra numbers start.
    extra_at: i64,
    extra: usize,
}

impl Coalesced {
    /// A buffer for tensors shaped like `tensors` (in their kind and on their device: fp32
    /// master weights) and `extra` more numbers.
    pub fn new(tensors: &[Tensor], extra: usize) -> Self {
        let sizes: Vec<Vec<i64>> = tensors.iter().map(Tensor::size).collect();
        let mut offsets = Vec::with_capacity(sizes.len());
        let mut total = 0i64;
        for s in &sizes {
            offsets.push(total);
            total += s.iter().product::<i64>();
        }
        let (kind, device) = tensors.first().map_or((Kind::Float, Device::Cpu), |t| (t.kind(), t.device()));
        let flat = Tensor::zeros([total + extra as i64], (kind, device));
        Self { flat, sizes, offsets, extra_at: total, extra }
    }

    /// Elements in the buffer.
    pub fn len(&self) -> usize {
        self.flat.numel()
    }

    /// Whether the buffer is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The slice of the buffer for tensor `i`, shaped like it.
    fn slot(&self, i: usize) -> Tensor {
        let n: i64 = self.sizes[i].iter().product();
        self.flat.narrow(0, self.offsets[i], n).view(self.sizes[i].as_slice())
    }

    /// Replaces each tensor's gradient, and each of `extra` (as many as the buffer was made
    /// for), by the sum over ranks of `scale` times it: with `scale` the rank's share of the
    /// global batch, gradients of batch means become the whole batch's. A missing gradient
    /// counts as zero and stays missing.
    pub fn all_reduce_gradients(
        &mut self,
        group: &ProcessGroup,
        params: &[Tensor],
        scale: f64,
        extra: &mut [f64],
    ) -> Result<(), DistError> {
        assert_eq!(extra.len(), self.extra, "the buffer's extra numbers");
        let tail = self.flat.narrow(0, self.extra_at, self.extra as i64);
        tch::no_grad(|| {
            for (i, p) in params.iter().enumerate() {
                let g = p.grad();
                let mut slot = self.slot(i);
                if g.defined() {
                    slot.copy_(&g);
                } else {
                    let _ = slot.zero_();
                }
            }
            tail.shallow_clone()
                .copy_(&Tensor::from_slice(extra).to_kind(tail.kind()).to_device(tail.device()));
            let _ = self.flat.g_mul_scalar_(scale);
        });
        group.all_reduce_sum(&self.flat)?;
        tch::no_grad(|| {
            for (i, p) in params.iter().enumerate() {
                let mut g = p.grad();
                if g.defined() {
                    g.copy_(&self.slot(i));
                }
            }
        });
        let summed = Vec::<f64>::try_from(&tail.to_kind(Kind::Double).to_device(Device::Cpu))
            .map_err(|e| DistError::Collective { op: "all-reduce", message: e.to_string() })?;
        extra.copy_from_slice(&summed);
        Ok(())
    }

    /// Gives every rank rank `root`'s values of `tensors` (parameters, optimiser state).
    pub fn broadcast(
        &mut self,
        group: &ProcessGroup,
        tensors: &[Tensor],
        root: usize,
    ) -> Result<(), DistError> {
        tch::no_grad(|| {
            for (i, t) in tensors.iter().enumerate() {
                self.slot(i).copy_(t);
            }
        });
        group.broadcast(&self.flat, root)?;
        tch::no_grad(|| {
            for (i, t) in tensors.iter().enumerate() {
                t.shallow_clone().copy_(&self.slot(i));
            }
        });
        Ok(())
    }
}

/// Gives every rank rank 0's `bytes` (a configuration, a report): their length first, then
/// them, through tensors on `device` (the group's kind: the CPU for Gloo, the rank's GPU for
/// NCCL).
pub fn broadcast_bytes(group: &ProcessGroup, bytes: &mut Vec<u8>, device: Device) -> Result<(), DistError> {
    let to_vec = |t: &Tensor| {
        Vec::<i64>::try_from(&t.to_kind(Kind::Int64).to_device(Device::Cpu))
            .map_err(|e| DistError::Collective { op: "broadcast", message: e.to_string() })
    };
    let len = Tensor::from_slice(&[bytes.len() as i64]).to_device(device);
    group.broadcast(&len, 0)?;
    let n = to_vec(&len)?[0].max(0) as usize;
    let buffer = if group.rank() == 0 {
        Tensor::from_slice(bytes.as_slice()).to_device(device)
    } else {
        Tensor::zeros([n as i64], (Kind::Uint8, device))
    };
    group.broadcast(&buffer, 0)?;
    if group.rank() != 0 {
        *bytes = Vec::<u8>::try_from(&buffer.to_device(Device::Cpu))
            .map_err(|e| DistError::Collective { op: "broadcast", message: e.to_string() })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env_of(pairs: &[(&str, &str)]) -> Result<Option<WorldEnv>, DistError> {
        let map: HashMap<String, String> =
            pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        WorldEnv::from_vars(|k| map.get(k).cloned())
    }

    #[test]
    fn torchrun_environment_is_read_and_checked() {
        assert_eq!(env_of(&[]).unwrap(), None);
        let e =
            env_of(&[("WORLD_SIZE", "4"), ("RANK", "3"), ("MASTER_ADDR", "node0"), ("MASTER_PORT", "29400")])
                .unwrap()
                .unwrap();
        assert_eq!((e.world_size, e.rank, e.local_rank, e.master_port), (4, 3, 3, 29400));
        assert_eq!((e.master_addr.as_str(), e.local_world_size), ("node0", 1));
        let local = env_of(&[("WORLD_SIZE", "2"), ("RANK", "1")]).unwrap().unwrap();
        assert_eq!(
            (local.master_addr.as_str(), local.master_port, local.local_world_size),
            ("127.0.0.1", 29500, 2)
        );
        assert!(matches!(env_of(&[("WORLD_SIZE", "2")]), Err(DistError::Env { var: "RANK", .. })));
        assert!(matches!(
            env_of(&[("WORLD_SIZE", "2"), ("RANK", "2")]),
            Err(DistError::Env { var: "RANK", .. })
        ));
        assert!(matches!(
            env_of(&[("WORLD_SIZE", "2"), ("RANK", "0"), ("MASTER_PORT", "70000")]),
            Err(DistError::Env { var: "MASTER_PORT", .. })
        ));
        assert!(matches!(
            env_of(&[("WORLD_SIZE", "x"), ("RANK", "0")]),
            Err(DistError::Env { var: "WORLD_SIZE", .. })
        ));
    }
}
