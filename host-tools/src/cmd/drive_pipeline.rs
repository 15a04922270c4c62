//! `drive --sim --encoder --real-time`'s camera path off the loop's thread: the loop renders
//! the frame when one is due and hands it to a worker thread that owns the ViT (candle's
//! matmuls on both cores), and the plant, the link and the controller tick on at 30 Hz
//! meanwhile; the features go down the link at the first tick after the pass is done. One
//! frame is in flight at a time: a frame due while the ViT is still busy is not captured
//! (counted as dropped), as a camera driver drops what its reader does not take.
//!
//! The capture leads its decision's due time by the pass's recent wall time (an exponential
//! average, in whole ticks, at most nine): the controller takes a decision within 100 ms of
//! its due time on an observation newer than the last, so a frame captured at the due time
//! itself would miss that window whenever the ViT takes longer than 100 ms, and wait a period.

use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use image::RgbImage;
use sim::config::{PHYSICS_HZ, TICKS_PER_STEP};
use sim::deployed::{Capture, FeatureSource};
use sim::plant::Plant;
use sim_camera::{view_of, ViewEncoder};

/// One frame's pass, as the worker returns it.
struct Encoded {
    features: Vec<u8>,
    preprocess: Duration,
    vit: Duration,
}

/// The ViT on its own thread (see the module's documentation).
pub struct Pipelined {
    to_worker: Option<Sender<RgbImage>>,
    from_worker: Receiver<Result<Encoded, String>>,
    worker: Option<JoinHandle<ViewEncoder>>,
    in_flight: bool,
    host_bottleneck: bool,
    /// Frames due while the ViT was still on the previous one.
    pub dropped: u64,
    /// The pass's recent wall time (seconds), from which the capture's lead.
    recent: Option<f64>,
}

/// Physics ticks (30 Hz) per decision (3 Hz).
const TICKS_PER_DECISION: u64 = TICKS_PER_STEP as u64;

impl Pipelined {
    pub fn spawn(mut encoder: ViewEncoder) -> Self {
        let host_bottleneck = encoder.host_bottleneck();
        let (to_worker, frames) = mpsc::channel::<RgbImage>();
        let (done, from_worker) = mpsc::channel();
        let worker = std::thread::spawn(move || {
            for img in frames {
                let t0 = Instant::now();
                let pass = encoder.preprocess(&img).and_then(|pixels| {
                    let t1 = Instant::now();
                    encoder.forward_counted(pixels).map(|features| Encoded {
                        features,
                        preprocess: t1 - t0,
                        vit: t1.elapsed(),
                    })
                });
                if done.send(pass.map_err(|e| e.to_string())).is_err() {
                    break;
                }
            }
            encoder
        });
        Pipelined {
            to_worker: Some(to_worker),
            from_worker,
            worker: Some(worker),
            in_flight: false,
            host_bottleneck,
            dropped: 0,
            recent: None,
        }
    }

    /// Ends the worker and gives its encoder back (its CPU count in it).
    pub fn finish(mut self) -> Option<ViewEncoder> {
        self.to_worker.take();
        self.worker.take().and_then(|w| w.join().ok())
    }

    fn send(&mut self, img: RgbImage) -> Result<(), String> {
        self.to_worker
            .as_ref()
            .and_then(|t| t.send(img).ok())
            .ok_or_else(|| "the ViT's thread has ended".to_string())?;
        self.in_flight = true;
        Ok(())
    }

    fn take(&mut self, wait: bool) -> Result<Option<Encoded>, String> {
        if !self.in_flight {
            return Ok(None);
        }
        let got = if wait {
            self.from_worker
                .recv()
                .map_err(|_| TryRecvError::Disconnected)
        } else {
            self.from_worker.try_recv()
        };
        match got {
            Ok(r) => {
                self.in_flight = false;
                r.map(Some)
            }
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => Err("the ViT's thread has ended".into()),
        }
    }
}

impl FeatureSource for Pipelined {
    fn features(&mut self, plant: &Plant<'_>, _frame: u32) -> Result<Vec<u8>, String> {
        self.take(true)?;
        self.send(view_of(plant))?;
        Ok(self.take(true)?.map(|e| e.features).unwrap_or_default())
    }

    /// `due` (the decision ticks) is not used: the capture leads them (see the module's
    /// documentation).
    fn poll_features(
        &mut self,
        plant: &Plant<'_>,
        _due: bool,
        frame: u32,
        at: &mut Capture<'_>,
    ) -> Result<Option<Vec<u8>>, String> {
        let tick = plant.ticks();
        if tick == 0 {
            // A new episode: a pass still running is the last episode's.
            self.take(true)?;
        }
        let ready = self.take(false)?.map(|e| {
            at.stages.preprocess.push(e.preprocess);
            at.stages.vit.push(e.vit);
            let pass = (e.preprocess + e.vit).as_secs_f64();
            self.recent = Some(self.recent.map_or(pass, |r| 0.8 * r + 0.2 * pass));
            e.features
        });
        let lead = self.recent.map_or(0, |r| {
            ((r * f64::from(PHYSICS_HZ)).ceil() as u64).min(TICKS_PER_DECISION - 1)
        });
        // The first frame at the goal; then `lead` ticks before each decision's due tick.
        let due = tick == 0 || (tick + lead).is_multiple_of(TICKS_PER_DECISION);
        if due {
            if self.in_flight {
                self.dropped += 1;
            } else {
                // Sent after the one ready now, if any: its id is the next.
                let id = frame + u32::from(ready.is_some());
                let t0 = Instant::now();
                let img = view_of(plant);
                at.stages.camera.push(t0.elapsed());
                at.observer
                    .camera(at.t_us, id, img.as_raw(), img.width(), img.height());
                self.send(img)?;
            }
        }
        Ok(ready)
    }

    fn host_bottleneck(&self) -> bool {
        self.host_bottleneck
    }
}
