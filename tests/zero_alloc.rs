//! A step through the full paper-size configuration performs zero heap allocations: policy-core
//! works only in the caller's buffers. A counting global allocator watches the step.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use policy_core::{AlignedBuf, Config, Episode, Features, Model, Odometry, PolarGoal, Projector};
use test_support::{random_blob, random_frame, Init};

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded unchanged to the system allocator, which upholds the
// `GlobalAlloc` contract; the counting itself never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::SeqCst) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
        // SAFETY: forwards the caller's layout to the system allocator unchanged.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<T>(f: impl FnOnce() -> T) -> (T, usize) {
    ALLOCATIONS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    let out = f();
    COUNTING.store(false, Ordering::SeqCst);
    (out, ALLOCATIONS.load(Ordering::SeqCst))
}

/// One test so that no other test thread allocates while counting is on.
#[test]
fn paper_size_steps_do_not_allocate() {
    for projector in [
        Projector::CrossAttention {
            queries: 4,
            heads: 4,
        },
        Projector::PureAttention {
            queries: 8,
            score: policy_core::AttentionScore::Dot,
        },
        Projector::LinearPatchwise { dim: 4 },
        Projector::SelfAttention {
            qk_dim: 64,
            value_dim: 4,
        },
    ] {
        let config = Config::paper(projector);
        let blob = AlignedBuf::from_bytes(&random_blob(&config, 5, &Init::FAN_IN));
        let frame = random_frame(&config, 9);
        let frame_f16: Vec<u8> = frame
            .iter()
            .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
            .collect();
        let (model, loads) = counted(|| Model::from_bytes(blob.as_bytes()).unwrap());
        assert_eq!(loads, 0, "loading the blob allocated");
        let req = model.requirements();
        let mut scratch = vec![0f32; req.scratch_f32];
        let mut hidden = vec![0f32; req.hidden_f32];
        let mut episode = Episode::new(&config, &mut hidden).unwrap();
        episode.start(PolarGoal { r: 4.0, phi: 0.1 }).unwrap();
        let odom = Odometry {
            x: 2.5,
            y: 0.1,
            theta: 0.05,
            v: 0.7,
            w: 0.0,
        }; // inside 2 m: a reset
        let (out, n) = counted(|| {
            model
                .step(&mut scratch, &mut episode, Features::F32(&frame), &odom)
                .unwrap()
        });
        assert!(out.reset);
        assert_eq!(
            n, 0,
            "{:?}: a whole-frame step allocated {n} times",
            projector
        );
        if projector.streams() {
            let (_, n) = counted(|| {
                let mut f = model.begin_frame(&mut scratch).unwrap();
                for chunk in frame_f16.chunks(2 * config.embed_dim * 16) {
                    f.push(Features::F16Le(chunk)).unwrap();
                }
                f.step(&mut episode, &odom).unwrap()
            });
            assert_eq!(n, 0, "{:?}: a streamed step allocated {n} times", projector);
        }
        // The step split over two cores (here both halves on this one).
        let mut products = vec![0f32; req.products_f32];
        let (_, n) = counted(|| {
            let hh = model
                .hidden_products(&episode, &odom, &mut products)
                .unwrap();
            model
                .project(&mut scratch, Features::F32(&frame))
                .unwrap()
                .step_with(&mut episode, &odom, &hh)
                .unwrap()
        });
        assert_eq!(n, 0, "{:?}: a two-core step allocated {n} times", projector);
    }
}
