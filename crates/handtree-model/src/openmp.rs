//! Rust loops on libtorch's own OpenMP threads.
//!
//! Between a step's parallel regions libtorch's OpenMP threads spin (libgomp's `GOMP_SPINCOUNT`,
//! 300,000 turns by default) before they sleep. A Rust kernel run between two libtorch ops on
//! threads of its own (rayon's) meets those spinning threads on the same cores: on 2 cores the
//! fused first block ([`crate::first_block`]) gained half as much on rayon as on one thread at
//! libgomp's short spin. Run on the OpenMP team itself (libgomp's `GOMP_parallel`, found in the
//! libgomp that libtorch loaded), the kernel takes the spinning threads' turn instead. Where
//! the process has no libgomp (a libtorch built with another OpenMP, or none), the loop runs
//! on rayon.

use std::ffi::{c_uint, c_void};
use std::sync::OnceLock;

use rayon::prelude::*;

/// `GOMP_parallel`'s signature.
type ParallelFn = unsafe extern "C" fn(extern "C" fn(*mut c_void), *mut c_void, c_uint, c_uint);
/// `omp_get_thread_num`'s and `omp_get_num_threads`'s.
type ThreadFn = unsafe extern "C" fn() -> i32;

/// libgomp's entry points, where the process has loaded libgomp.
struct Gomp {
    /// `void GOMP_parallel(void (*fn)(void *), void *data, unsigned num_threads, unsigned flags)`:
    /// runs `fn(data)` on every thread of a new team (0 threads: the default, which libtorch's
    /// `set_num_threads` sets), the caller included, and returns when all have.
    parallel: ParallelFn,
    thread_num: ThreadFn,
    num_threads: ThreadFn,
}

fn gomp() -> Option<&'static Gomp> {
    static GOMP: OnceLock<Option<Gomp>> = OnceLock::new();
    GOMP.get_or_init(|| {
        let find = |name: &std::ffi::CStr| {
            // SAFETY: dlsym with RTLD_DEFAULT only looks a symbol up among the loaded objects.
            let p = unsafe { libc::dlsym(libc::RTLD_DEFAULT, name.as_ptr()) };
            (!p.is_null()).then_some(p)
        };
        let (p, t, n) =
            (find(c"GOMP_parallel")?, find(c"omp_get_thread_num")?, find(c"omp_get_num_threads")?);
        // SAFETY: libgomp's exported symbols of these names have these C signatures (its ABI
        // since GCC 4.9).
        unsafe {
            Some(Gomp {
                parallel: std::mem::transmute::<*mut c_void, ParallelFn>(p),
                thread_num: std::mem::transmute::<*mut c_void, ThreadFn>(t),
                num_threads: std::mem::transmute::<*mut c_void, ThreadFn>(n),
            })
        }
    })
    .as_ref()
}

/// What each thread of the team reads: the tasks and the work, and where a panic is kept.
struct Team<'a> {
    tasks: usize,
    work: &'a (dyn Fn(usize) + Sync),
    gomp: &'static Gomp,
    panic: std::sync::Mutex<Option<Box<dyn std::any::Any + Send>>>,
}

extern "C" fn member(data: *mut c_void) {
    // SAFETY: `data` is the `Team` that `for_each_task` passed, alive until GOMP_parallel returns.
    let team = unsafe { &*(data as *const Team<'_>) };
    // SAFETY: called on a thread of the team GOMP_parallel started.
    let (me, size) =
        unsafe { ((team.gomp.thread_num)() as usize, ((team.gomp.num_threads)() as usize).max(1)) };
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        for task in (me..team.tasks).step_by(size) {
            (team.work)(task);
        }
    }));
    if let Err(p) = run {
        team.panic.lock().unwrap_or_else(|e| e.into_inner()).get_or_insert(p);
    }
}

/// Calls `work(task)` for every task in `0..tasks`, spread over libtorch's OpenMP threads
/// (thread `t` of `n` takes tasks `t, t + n, ...`), and returns when all are done. A panic in
/// `work` is raised again here.
pub(crate) fn for_each_task(tasks: usize, work: &(dyn Fn(usize) + Sync)) {
    let Some(gomp) = gomp() else {
        (0..tasks).into_par_iter().for_each(work);
        return;
    };
    let team = Team { tasks, work, gomp, panic: std::sync::Mutex::new(None) };
    // SAFETY: `member` reads `team` only while GOMP_parallel runs, which returns after every
    // thread of the team has returned from it.
    unsafe { (gomp.parallel)(member, &team as *const Team<'_> as *mut c_void, 0, 0) };
    if let Some(p) = team.panic.into_inner().unwrap_or_else(|e| e.into_inner()) {
        std::panic::resume_unwind(p);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Every task runs once, on the OpenMP team where libtorch loaded libgomp.
    #[test]
    fn every_task_runs_once() {
        let _ = tch::get_num_threads(); // libtorch (and its libgomp) loaded
        let counts: Vec<AtomicUsize> = (0..37).map(|_| AtomicUsize::new(0)).collect();
        for_each_task(counts.len(), &|t| {
            counts[t].fetch_add(1, Ordering::Relaxed);
        });
        assert!(counts.iter().all(|c| c.load(Ordering::Relaxed) == 1));
        for_each_task(0, &|_| panic!("no tasks"));
    }

    /// A panic in a task comes back to the caller.
    #[test]
    fn a_panic_comes_back() {
        let r = std::panic::catch_unwind(|| for_each_task(4, &|t| assert!(t != 2, "task two")));
        assert!(r.is_err());
    }
}
