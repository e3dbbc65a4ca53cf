//! `handtree train --nproc N`: starts N ranks of a data-parallel job on this machine, as
//! `torchrun --nproc-per-node N` does: the same binary and arguments (less `--nproc`), each
//! process with torchrun's environment (MASTER_ADDR 127.0.0.1, a free MASTER_PORT unless one is
//! set, WORLD_SIZE, RANK, LOCAL_RANK, LOCAL_WORLD_SIZE). Rank 0 prints; the others print only
//! errors. When rank 0 fails the others are ended at once (the job's store went with it); when
//! another rank fails, rank 0 is given a grace period to stop on its own and report which rank
//! stopped, and the rest are then ended.

use std::ffi::OsString;
use std::os::unix::process::CommandExt as _;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

/// How long the other ranks may take to stop on their own once one has failed.
const GRACE: Duration = Duration::from_secs(15);

/// The command line of the ranks: this process's arguments without `--nproc N`.
fn rank_args(args: impl IntoIterator<Item = OsString>) -> Vec<OsString> {
    let mut out = Vec::new();
    let mut skip_value = false;
    for a in args {
        if std::mem::take(&mut skip_value) {
            continue;
        }
        match a.to_str() {
            Some("--nproc") => skip_value = true,
            Some(s) if s.starts_with("--nproc=") => {}
            _ => out.push(a),
        }
    }
    out
}

/// A TCP port free on loopback now (for the store of rank 0).
fn free_port() -> Result<u16> {
    let socket =
        std::net::TcpListener::bind("127.0.0.1:0").context("cannot find a free port on 127.0.0.1")?;
    Ok(socket.local_addr()?.port())
}

/// Starts `nproc` ranks and waits for them; fails naming every rank that failed.
pub fn run_local(nproc: usize) -> Result<()> {
    if nproc == 0 {
        bail!("--nproc must be at least 1");
    }
    if std::env::var_os("WORLD_SIZE").is_some() {
        bail!("--nproc starts its own ranks: unset WORLD_SIZE (it is set for ranks started by a launcher)");
    }
    let exe = std::env::current_exe().context("cannot find this binary to start the ranks")?;
    let args = rank_args(std::env::args_os().skip(1));
    let port = match std::env::var("MASTER_PORT") {
        Ok(p) => p,
        Err(_) => free_port()?.to_string(),
    };
    let mut children: Vec<Option<Child>> = Vec::with_capacity(nproc);
    for rank in 0..nproc {
        let mut spawned = Command::new(&exe);
        spawned
            .args(&args)
            .env("MASTER_ADDR", "127.0.0.1")
            .env("MASTER_PORT", &port)
            .env("WORLD_SIZE", nproc.to_string())
            .env("RANK", rank.to_string())
            .env("LOCAL_RANK", rank.to_string())
            .env("LOCAL_WORLD_SIZE", nproc.to_string())
            .stdin(Stdio::null())
            .stdout(if rank == 0 { Stdio::inherit() } else { Stdio::null() });
        // A rank outlives no launcher: killed with it (kill -9 included), it cannot go on
        // writing the run folder unobserved.
        // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
        unsafe {
            spawned.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        let spawned = spawned.spawn();
        match spawned {
            Ok(child) => children.push(Some(child)),
            Err(e) => {
                end(&mut children);
                return Err(e).with_context(|| format!("cannot start rank {rank} ({})", exe.display()));
            }
        }
    }
    let mut statuses: Vec<Option<ExitStatus>> = vec![None; nproc];
    // When the ranks still running are ended, once one has failed.
    let mut end_at: Option<Instant> = None;
    let mut ended_by_us = vec![false; nproc];
    while statuses.iter().any(Option::is_none) {
        for (rank, slot) in children.iter_mut().enumerate() {
            if let Some(child) = slot
                && let Some(status) = child.try_wait().with_context(|| format!("rank {rank}"))?
            {
                statuses[rank] = Some(status);
                *slot = None;
                if !status.success() && end_at.is_none() {
                    // Rank 0's failure leaves the others nothing to wait for.
                    end_at = Some(Instant::now() + if rank == 0 { Duration::ZERO } else { GRACE });
                }
            }
        }
        if end_at.is_some_and(|t| Instant::now() >= t) {
            for (rank, slot) in children.iter_mut().enumerate() {
                if let Some(mut child) = slot.take() {
                    let _ = child.kill();
                    statuses[rank] = child.wait().ok();
                    ended_by_us[rank] = true;
                }
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let failed: Vec<String> = statuses
        .iter()
        .enumerate()
        .filter(|(_, s)| !s.is_some_and(|s| s.success()))
        .map(|(rank, s)| match (s, ended_by_us[rank]) {
            (_, true) => format!("rank {rank} was ended by the launcher"),
            (Some(s), false) => format!("rank {rank} failed ({s})"),
            (None, false) => format!("rank {rank} could not be waited for"),
        })
        .collect();
    if failed.is_empty() { Ok(()) } else { bail!("{}", failed.join("; ")) }
}

/// Ends the ranks already started (a later one could not be).
fn end(children: &mut [Option<Child>]) {
    for child in children.iter_mut().flatten() {
        let _ = child.kill();
        let _ = child.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ranks_get_every_argument_but_nproc() {
        let args = |v: &[&str]| v.iter().map(OsString::from).collect::<Vec<_>>();
        assert_eq!(
            rank_args(args(&["train", "--nproc", "2", "--out", "r", "--nproc=3", "--steps", "5"])),
            args(&["train", "--out", "r", "--steps", "5"])
        );
    }
}
