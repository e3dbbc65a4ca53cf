//! Data-parallel training over libtorch's c10d (`handtree-c10d`): N processes (ranks), each with
//! the whole model, each computing the gradient of its share of every global batch; the shares'
//! gradients are summed, weighted by share, so that every rank takes the step one process would
//! take on the whole batch (PyTorch's DistributedDataParallel, without its overlap of backward
//! and communication).
//!
//! Rank 0 is the run's writer: it prepares the run (configuration, template, centre stage,
//! checkpoint), gives the others what they need to follow, validates, and alone writes to the
//! run folder. The other ranks read their training frames themselves.

use std::ops::Range;
use std::time::Duration;

use handtree_c10d::{Backend, Coalesced, DistError, ProcessGroup, broadcast_bytes};
pub use handtree_c10d::{HAS_GLOO, WorldEnv, has_nccl};
use tch::{Device, Kind, Tensor};

use crate::error::TrainError;

/// How long ranks wait for rank 0 while it prepares the run (its centre stage trains then): a
/// rank 0 that dies ends the wait at once (its connections close); one that hangs, after this.
const SETUP_TIMEOUT: Duration = Duration::from_secs(6 * 3600);
/// How long the survivors of a failed collective wait for each other before naming the ranks
/// that did not check in.
const DIAGNOSIS_GRACE: Duration = Duration::from_secs(2);

/// This process's place in a data-parallel job and its process group.
pub struct DataParallel {
    group: ProcessGroup,
    env: WorldEnv,
    /// Where the collectives' tensors live: the CPU for Gloo, this rank's GPU for NCCL.
    device: Device,
}

impl DataParallel {
    /// Joins the job of `env` for a run on `device` (Gloo on the CPU, NCCL on CUDA); `timeout`
    /// bounds every collective of the training loop, so a rank that dies or hangs stops the
    /// others within it.
    pub fn join(env: &WorldEnv, device: Device, timeout: Duration) -> Result<Self, TrainError> {
        let group =
            ProcessGroup::init(env, Backend::for_device(device), timeout).map_err(TrainError::Parallel)?;
        Ok(Self { group, env: env.clone(), device })
    }

    /// The device this rank trains on: on CUDA, the GPU of its local rank.
    pub fn device(env: &WorldEnv, device: Device) -> Device {
        if device.is_cuda() { Device::Cuda(env.local_rank) } else { device }
    }

    /// This process's rank.
    pub fn rank(&self) -> usize {
        self.group.rank()
    }

    /// Ranks in the job.
    pub fn world_size(&self) -> usize {
        self.group.world_size()
    }

    /// Whether this rank writes the run folder (rank 0).
    pub fn is_writer(&self) -> bool {
        self.rank() == 0
    }

    /// libtorch threads for this rank: the machine's `threads` (0: its cores) shared among the
    /// ranks on it, at least one.
    pub fn threads(&self, threads: usize) -> usize {
        let total =
            if threads > 0 { threads } else { std::thread::available_parallelism().map_or(1, |n| n.get()) };
        (total / self.env.local_world_size.max(1)).max(1)
    }

    /// A collective failure at `step`, with the diagnosis of which rank stopped.
    pub(crate) fn failed(&self, step: usize, error: DistError) -> TrainError {
        let diagnosis = self.group.diagnose(step, DIAGNOSIS_GRACE);
        TrainError::Parallel(DistError::Collective {
            op: "training",
            message: format!("step {step}: {error}; {diagnosis}"),
        })
    }

    /// Gives every rank rank 0's `text` (`Err`: rank 0 stopped for that reason, and the other
    /// ranks stop with it). Waits as long as rank 0's preparation may take.
    pub(crate) fn share_text(&self, text: Result<String, String>) -> Result<String, TrainError> {
        let mut bytes = match &text {
            Ok(t) => format!("ok\n{t}").into_bytes(),
            Err(e) => format!("err\n{e}").into_bytes(),
        };
        let _ = self.group.set_timeout(SETUP_TIMEOUT);
        let shared = broadcast_bytes(&self.group, &mut bytes, self.device);
        let _ = self.group.set_timeout(self.group.timeout());
        shared.map_err(|e| self.failed(0, e))?;
        let text = String::from_utf8_lossy(&bytes).into_owned();
        match text.split_once('\n') {
            Some(("ok", t)) => Ok(t.to_string()),
            Some(("err", e)) if self.is_writer() => Err(TrainError::Run(e.to_string())),
            Some(("err", e)) => Err(TrainError::Run(format!("rank 0 stopped: {e}"))),
            _ => Err(TrainError::Run("rank 0 sent a malformed message".into())),
        }
    }

    /// Gives every rank rank 0's values of `tensors` (in place, through one buffer).
    pub(crate) fn share_tensors(&self, tensors: &[Tensor]) -> Result<(), TrainError> {
        Coalesced::new(tensors, 0).broadcast(&self.group, tensors, 0).map_err(|e| self.failed(0, e))
    }

    /// Gives every rank rank 0's `numbers`.
    pub(crate) fn share_numbers(&self, numbers: &mut [f64]) -> Result<(), TrainError> {
        let t = Tensor::from_slice(numbers).to_device(self.device);
        self.group.broadcast(&t, 0).map_err(|e| self.failed(0, e))?;
        let shared = Vec::<f64>::try_from(&t.to_kind(Kind::Double).to_device(Device::Cpu))?;
        numbers.copy_from_slice(&shared);
        Ok(())
    }

    /// The end of a job: every rank waits here until rank 0 has written the run, so that a
    /// rank exits successfully only if the whole job did.
    pub(crate) fn finish(&self, step: usize) -> Result<(), TrainError> {
        self.group.barrier().map_err(|e| self.failed(step, e))
    }

    /// The gradient synchronisation of the training loop for `params`, with `extra` numbers
    /// summed beside the gradients.
    pub(crate) fn gradients(&self, params: &[Tensor], extra: usize) -> GradientSync<'_> {
        GradientSync { parallel: self, flat: Coalesced::new(params, extra) }
    }
}

/// The per-step all-reduce of a model's gradients (one flat buffer, allocated once).
pub(crate) struct GradientSync<'a> {
    parallel: &'a DataParallel,
    flat: Coalesced,
}

impl GradientSync<'_> {
    /// After this rank's backward pass of `step` on `share` of the global `batch`: every
    /// gradient, and each of `extra`, becomes the global batch's (the sum of the ranks' values
    /// weighted by their shares). `step` is marked in the store first, for the diagnosis of a
    /// rank that stops.
    pub(crate) fn all_reduce(
        &mut self,
        params: &[Tensor],
        step: usize,
        share: &Range<usize>,
        batch: usize,
        extra: &mut [f64],
    ) -> Result<(), TrainError> {
        let p = self.parallel;
        p.group.mark_step(step).map_err(|e| p.failed(step, e))?;
        let weight = share.len() as f64 / batch as f64;
        self.flat.all_reduce_gradients(&p.group, params, weight, extra).map_err(|e| p.failed(step, e))
    }
}
