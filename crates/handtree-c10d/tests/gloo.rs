//! The shim against libtorch's Gloo, with the ranks of a job as threads of this test (each its
//! own store client and process group, as separate processes would be).

use std::time::{Duration, Instant};

use handtree_c10d::{Backend, Coalesced, DistError, HAS_GLOO, ProcessGroup, WorldEnv, broadcast_bytes};
use tch::{Kind, Tensor};

/// Whether to run: a build without gloo's headers skips, unless HANDTREE_REQUIRE_GLOO says
/// it must not (CI).
fn gloo() -> bool {
    if !HAS_GLOO {
        assert!(std::env::var_os("HANDTREE_REQUIRE_GLOO").is_none(), "built without gloo's headers");
        eprintln!("skipped: built without gloo's headers (scripts/setup-torch.sh fetches them)");
    }
    HAS_GLOO
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn env(port: u16, rank: usize, world: usize) -> WorldEnv {
    WorldEnv {
        master_addr: "127.0.0.1".into(),
        master_port: port,
        world_size: world,
        rank,
        local_rank: rank,
        local_world_size: world,
        interface: None,
        agent_store: false,
    }
}

/// Runs `f(group)` on `world` ranks at once; returns their results in rank order.
fn ranks<T: Send>(world: usize, timeout: Duration, f: impl Fn(ProcessGroup) -> T + Sync) -> Vec<T> {
    let port = free_port();
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..world)
            .map(|r| {
                let f = &f;
                s.spawn(move || f(ProcessGroup::init(&env(port, r, world), Backend::Gloo, timeout).unwrap()))
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

#[test]
fn collectives_sum_broadcast_and_wait() {
    if !gloo() {
        return;
    }
    let results = ranks(3, Duration::from_secs(30), |g| {
        let r = g.rank() as f32;
        let t = Tensor::from_slice(&[1.0f32, 2.0, 3.0]) * f64::from(r + 1.0);
        g.all_reduce_sum(&t).unwrap();
        let b = Tensor::from_slice(&[r, -r]);
        g.broadcast(&b, 2).unwrap();
        g.barrier().unwrap();
        let mut bytes = if g.rank() == 0 { b"config = 1\n".to_vec() } else { Vec::new() };
        broadcast_bytes(&g, &mut bytes, tch::Device::Cpu).unwrap();
        (Vec::<f32>::try_from(&t).unwrap(), Vec::<f32>::try_from(&b).unwrap(), bytes)
    });
    for (sum, b, bytes) in results {
        assert_eq!(sum, vec![6.0, 12.0, 18.0]);
        assert_eq!(b, vec![2.0, -2.0]);
        assert_eq!(bytes, b"config = 1\n");
    }
}

/// Gradients of differently shaped parameters (one without a gradient, one channels-last) go
/// through one buffer and come back as the scaled sum; parameters broadcast the same way.
#[test]
fn coalesced_gradients_and_parameters() {
    if !gloo() {
        return;
    }
    let results = ranks(2, Duration::from_secs(30), |g| {
        let r = g.rank() as f64;
        let conv =
            Tensor::ones([2, 3, 2, 2], (Kind::Float, tch::Device::Cpu)).contiguous().set_requires_grad(true);
        let bias = Tensor::from_slice(&[0.5f32, 1.5]).set_requires_grad(true);
        let unused = Tensor::from_slice(&[7.0f32]).set_requires_grad(true);
        ((&conv * (r + 1.0)).sum(Kind::Float) + (&bias * (10.0 * (r + 1.0))).sum(Kind::Float)).backward();
        let params = vec![conv.shallow_clone(), bias.shallow_clone(), unused.shallow_clone()];
        let mut flat = Coalesced::new(&params, 2);
        assert_eq!(flat.len(), 24 + 2 + 1 + 2);
        let mut extra = [r + 1.0, if g.rank() == 0 { 1.0 } else { 0.0 }];
        flat.all_reduce_gradients(&g, &params, 0.5, &mut extra).unwrap();
        // Rank 0's values everywhere.
        tch::no_grad(|| {
            let _ = bias.shallow_clone().fill_(r);
        });
        flat.broadcast(&g, &params, 0).unwrap();
        (
            Vec::<f32>::try_from(&conv.grad().flatten(0, -1)).unwrap(),
            Vec::<f32>::try_from(&bias.grad()).unwrap(),
            Vec::<f32>::try_from(&bias).unwrap(),
            unused.grad().defined(),
            extra,
        )
    });
    for (conv, bias, bias_value, unused, extra) in results {
        assert_eq!(extra, [1.5, 0.5]);
        // 0.5 * (1 + 2) and 0.5 * (10 + 20).
        assert!(conv.iter().all(|&v| v == 1.5));
        assert_eq!(bias, vec![15.0, 15.0]);
        assert_eq!(bias_value, vec![0.0, 0.0]);
        assert!(!unused);
    }
}

#[test]
fn a_port_in_use_is_an_error_naming_it() {
    if !gloo() {
        return;
    }
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let t0 = Instant::now();
    let err = ProcessGroup::init(&env(port, 0, 2), Backend::Gloo, Duration::from_secs(20)).err().unwrap();
    assert_eq!(err, DistError::PortInUse { host: "127.0.0.1".into(), port });
    assert!(err.to_string().contains(&port.to_string()), "{err}");
    assert!(t0.elapsed() < Duration::from_secs(10), "took {:?}", t0.elapsed());
}

/// A rank that leaves makes the other's next collective fail, not hang, and the diagnosis
/// names it.
#[test]
fn a_rank_that_stops_is_named() {
    if !gloo() {
        return;
    }
    let results = ranks(2, Duration::from_secs(5), |g| {
        let t = Tensor::from_slice(&[1.0f32]);
        g.mark_step(1).unwrap();
        g.all_reduce_sum(&t).unwrap();
        if g.rank() == 1 {
            drop(g); // rank 1 stops after step 1
            return None;
        }
        std::thread::sleep(Duration::from_millis(300));
        g.mark_step(2).unwrap();
        let t0 = Instant::now();
        let err = g.all_reduce_sum(&t).expect_err("the all-reduce cannot succeed alone");
        let waited = t0.elapsed();
        Some((err, waited, g.diagnose(2, Duration::from_millis(500))))
    });
    let (err, waited, diagnosis) = results[0].clone().unwrap();
    assert!(matches!(err, DistError::Collective { op: "all-reduce", .. }), "{err}");
    assert!(waited < Duration::from_secs(8), "waited {waited:?}");
    assert!(diagnosis.contains("rank 1 (last at step 1)"), "{diagnosis}");
}
