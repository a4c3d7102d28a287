//! The capture: take a stereo pair, rectify it, and localise the crop's targets in it.
//!
//! In the field this is a job off the control loop's thread ([`Background`], on tokio's blocking
//! pool): a GigE pair, its rectification and the detector take hundreds of milliseconds, and the
//! loop must go on beating the controller's watchdog, reading the arm's state and watching the
//! clock meanwhile (the blocking camera driver keeps its own threads; the job talks to the loop by a
//! channel). In the simulator it runs where it is asked for ([`Inline`]): the simulated clock stands
//! still while it runs and a capture costs a fixed simulated budget instead, so a run stays the same
//! whatever the host's speed.
//!
//! The job says when the frame has arrived, apart from the answer, so that the loop's liveness
//! watch ([`crate::supervisor::liveness`]) times the camera and not the detector.

use crate::recording::{CaptureRecord, Recorder};
use crate::remeasure::Expected;
use crate::runner::TargetFinder;
use crate::sequencer::Event;
use drivers::arm::Joints;
use drivers::camera::StereoCamera;
use drivers::clock::Clock;
use drivers::crop::Crop;
use nalgebra::Isometry3;
use perception::Rectification;
use perception::localize::RectifiedPair;
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, TryRecvError, channel};
use std::time::Instant;

/// One capture: what to look for, and where the arm held the camera when it was asked for.
#[derive(Clone, Debug)]
pub struct Request {
    pub crop: Crop,
    /// Where a second look expects its target.
    pub expected: Option<Expected>,
    pub flange: Isometry3<f64>,
    pub joints: Joints,
    /// The runner's clock when the capture was asked for: the recording's stamp of the pair.
    pub at_s: f64,
    /// Where the rectified pair and what perception found in it are recorded, if anywhere (after
    /// perception, so the recording costs the capture nothing but a hand-over).
    pub recorder: Option<Recorder>,
}

/// What a capture delivers, in this order.
#[derive(Debug)]
pub enum News {
    /// The pair has arrived: the camera is live.
    Frame,
    /// The capture is over: the sequencer's event (`Localised` or `CaptureFailed`) and the seconds
    /// perception took.
    Done { event: Event, perception_s: f64 },
}

/// Takes captures for the runner.
pub trait Capture {
    /// Starts a capture. A capture asked for while one is still running (the sequencer's retry after
    /// its deadline) is answered by the one running: the camera is busy with exactly that.
    fn start(&mut self, request: Request);
    /// The next news of the capture under way, if some has come.
    fn poll(&mut self) -> Option<News>;
}

/// Takes the pair, rectifies and localises: the work of a capture, wherever it runs. `now` times
/// perception; `frame` is called the moment the pair has arrived.
fn perceive<S: StereoCamera + ?Sized, F: TargetFinder + ?Sized>(
    camera: &mut S,
    finder: &mut F,
    rect: &Rectification,
    request: &Request,
    now: impl Fn() -> f64,
    mut frame: impl FnMut(),
) -> News {
    let pair = match camera.next_pair() {
        Ok(f) => f,
        Err(e) => return failed(e.to_string()),
    };
    frame();
    let t0 = now();
    let (left, right) = rect.rectify_pair(&pair.left, &pair.right);
    let pair = RectifiedPair {
        rectification: rect,
        left: &left,
        right: &right,
    };
    let found = finder.find(&pair, request.crop, request.expected.as_ref());
    let perception_s = now() - t0;
    if let Some(r) = &request.recorder {
        r.capture(CaptureRecord {
            t: request.at_s,
            crop: request.crop,
            expected: request.expected,
            left,
            right,
            found: found.clone(),
            flange: request.flange,
        });
    }
    let event = match found {
        Ok(targets) => Event::Localised {
            targets,
            flange: request.flange,
            joints: request.joints,
        },
        Err(e) => Event::CaptureFailed(format!("detection: {e}")),
    };
    News::Done {
        event,
        perception_s,
    }
}

/// A capture that failed before perception.
fn failed(why: String) -> News {
    News::Done {
        event: Event::CaptureFailed(why),
        perception_s: 0.0,
    }
}

/// A capture done on the spot, on the caller's thread, timed by the caller's clock.
pub struct Inline<'a, S, F, C> {
    pub camera: &'a mut S,
    pub finder: &'a mut F,
    pub rectification: &'a Rectification,
    pub clock: &'a C,
    news: VecDeque<News>,
}

impl<'a, S, F, C> Inline<'a, S, F, C> {
    pub fn new(
        camera: &'a mut S,
        finder: &'a mut F,
        rectification: &'a Rectification,
        clock: &'a C,
    ) -> Self {
        Self {
            camera,
            finder,
            rectification,
            clock,
            news: VecDeque::new(),
        }
    }
}

impl<S: StereoCamera, F: TargetFinder, C: Clock> Capture for Inline<'_, S, F, C> {
    fn start(&mut self, request: Request) {
        let mut arrived = false;
        let done = perceive(
            self.camera,
            self.finder,
            self.rectification,
            &request,
            || self.clock.now(),
            || arrived = true,
        );
        if arrived {
            self.news.push_back(News::Frame);
        }
        self.news.push_back(done);
    }

    fn poll(&mut self) -> Option<News> {
        self.news.pop_front()
    }
}

/// The camera and the finder, which a running job holds and hands back with its answer.
struct Parts<S, F> {
    camera: S,
    finder: F,
}

enum Message<S, F> {
    Frame,
    Done(News, Parts<S, F>),
}

/// Captures as jobs on tokio's blocking pool, timed on the host's clock (wall seconds).
pub struct Background<S, F> {
    runtime: tokio::runtime::Handle,
    rectification: Arc<Rectification>,
    /// Here between jobs; with the job while it runs; gone with a job that died.
    parts: Option<Parts<S, F>>,
    running: Option<Receiver<Message<S, F>>>,
    /// An answer given without a job.
    refused: Option<News>,
}

impl<S, F> Background<S, F>
where
    S: StereoCamera + Send + 'static,
    F: TargetFinder + Send + 'static,
{
    pub fn new(
        runtime: tokio::runtime::Handle,
        camera: S,
        finder: F,
        rectification: Arc<Rectification>,
    ) -> Self {
        Self {
            runtime,
            rectification,
            parts: Some(Parts { camera, finder }),
            running: None,
            refused: None,
        }
    }
}

impl<S, F> Capture for Background<S, F>
where
    S: StereoCamera + Send + 'static,
    F: TargetFinder + Send + 'static,
{
    fn start(&mut self, request: Request) {
        let Some(mut parts) = self.parts.take() else {
            if self.running.is_none() {
                self.refused = Some(failed(
                    "the camera went with a capture job that died".into(),
                ));
            }
            return;
        };
        let (tx, rx) = channel();
        let rect = self.rectification.clone();
        self.running = Some(rx);
        self.runtime.spawn_blocking(move || {
            let started = Instant::now();
            let news = perceive(
                &mut parts.camera,
                &mut parts.finder,
                &rect,
                &request,
                || started.elapsed().as_secs_f64(),
                || drop(tx.send(Message::Frame)),
            );
            // A loop that has ended no longer listens: the parts are dropped with the message.
            let _ = tx.send(Message::Done(news, parts));
        });
    }

    fn poll(&mut self) -> Option<News> {
        if let Some(news) = self.refused.take() {
            return Some(news);
        }
        let rx = self.running.as_ref()?;
        match rx.try_recv() {
            Ok(Message::Frame) => Some(News::Frame),
            Ok(Message::Done(news, parts)) => {
                self.parts = Some(parts);
                self.running = None;
                Some(news)
            }
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => {
                // The job ended without its answer: it panicked, and took the camera with it.
                self.running = None;
                Some(failed("the capture job died".into()))
            }
        }
    }
}
