//! The cell's stereo head: two emulated GigE cameras, left and right of one ZED 2 HD rig, that see
//! the virtual row from where the rig really is at each trigger; or that rig as one emulated ZED 2
//! (`--zed2`, [`LiveSensor`]), whose frames are exposed from where the rig is at each frame's start.
//!
//! A ZED 2 exposes both sensors together on one clock; the host triggers its two cameras at once
//! (`drivers::camera::gige::GigeStereo`). So the two triggers of one pair, arriving within
//! [`PAIR_WINDOW`] of each other, are one exposure: the arm's pose and the world (targets taken so
//! far) are sampled at the first trigger, rendered once for both eyes (the renderer renders a pair
//! in one call), and each camera streams its eye. The render takes hundreds of milliseconds and
//! runs in the first camera's stream thread to ask for it (the other waits for the same render);
//! the frames are stamped with their triggers' arrival, so a frame shows what the camera saw when
//! it was stamped, however late it is sent.
//!
//! A real camera renders nothing: its sensor and processor are its own. The emulator's render
//! shares the host's processors with the links, so it runs on a pool of its own at a lower
//! priority ([`RENDER_NICE`]): a render on every core must not hold up the firmware's loop or the
//! host's heartbeat (the 200 ms watchdog tripped so, in a test rendering beside a moving arm).

use crate::arm::VirtualArm;
use crate::gige::live::{Exposure, LiveView};
use crate::gige::scene::{Scene, Side};
use crate::render::{StereoRender, StereoRenderer};
use crate::rig::{Mount, camera_in_base};
use crate::world::World;
use crate::zed2::device::LiveSensor;
use drivers::arm::Arm;
use drivers::camera::files::ZedResolution;
use image::RgbImage;
use nalgebra::Isometry3;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// Nice value of the render threads (0 is the default, 19 the lowest priority): under load they
/// get about a tenth of a core's share against a thread at 0.
pub const RENDER_NICE: i32 = 10;

/// Two triggers closer than this are one pair. Wide enough for a loaded host's two trigger
/// threads, far below any trigger period (a pair's render alone takes longer).
pub const PAIR_WINDOW: Duration = Duration::from_millis(50);

/// One exposure of the rig, rendered once for both eyes.
struct Shot {
    camera_in_base: Isometry3<f64>,
    world: World,
    seed: u64,
    render: OnceLock<StereoRender>,
}

/// The latest shot and which eyes have taken it.
struct Latest {
    at: Instant,
    shot: Arc<Shot>,
    taken: [bool; 2],
}

/// The rig: renderer, what it looks at, where it is.
pub struct Head {
    renderer: StereoRenderer,
    pool: rayon::ThreadPool,
    world: Arc<Mutex<World>>,
    arm: VirtualArm,
    mount: Mount,
    sensor: (u32, u32),
    latest: Mutex<Option<Latest>>,
    shots: AtomicU64,
}

fn index(side: Side) -> usize {
    match side {
        Side::Left => 0,
        Side::Right => 1,
    }
}

impl Head {
    /// A rig at `mount` on `arm` (or fixed) looking at `world`, streaming `sensor` (width, height).
    pub fn new(
        renderer: StereoRenderer,
        world: Arc<Mutex<World>>,
        arm: VirtualArm,
        mount: Mount,
        sensor: (u32, u32),
    ) -> anyhow::Result<Arc<Self>> {
        let pool = rayon::ThreadPoolBuilder::new()
            .thread_name(|i| format!("render {i}"))
            .start_handler(|_| yield_to_links())
            .build()?;
        Ok(Arc::new(Self {
            renderer,
            pool,
            world,
            arm,
            mount,
            sensor,
            latest: Mutex::new(None),
            shots: AtomicU64::new(0),
        }))
    }

    /// The camera of one eye.
    pub fn eye(self: &Arc<Self>, side: Side) -> Arc<dyn LiveView> {
        Arc::new(Eye {
            head: Arc::clone(self),
            side,
        })
    }

    /// The shot `side` takes at `now`: the latest one if it is younger than the pair window and
    /// this eye has not taken it yet, else a new one sampled now.
    fn shot(&self, side: Side, now: Instant) -> Arc<Shot> {
        let mut latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(l) = latest.as_mut()
            && now.saturating_duration_since(l.at) <= PAIR_WINDOW
            && !l.taken[index(side)]
        {
            l.taken[index(side)] = true;
            return Arc::clone(&l.shot);
        }
        let shot = Arc::new(self.sample());
        let mut taken = [false; 2];
        taken[index(side)] = true;
        *latest = Some(Latest {
            at: now,
            shot: Arc::clone(&shot),
            taken,
        });
        shot
    }
}

impl Head {
    /// An exposure now: where the rig is and what the world holds at this moment.
    fn sample(&self) -> Shot {
        let mut arm = self.arm.clone();
        let flange = arm
            .state()
            .expect("the virtual arm's state cannot fail")
            .flange;
        Shot {
            camera_in_base: camera_in_base(&self.mount, &flange),
            world: self.world.lock().unwrap_or_else(|p| p.into_inner()).clone(),
            seed: self.shots.fetch_add(1, Ordering::Relaxed),
            render: OnceLock::new(),
        }
    }

    /// Renders `shot` on the render pool.
    fn develop<'a>(&self, shot: &'a Shot) -> &'a StereoRender {
        shot.render.get_or_init(|| {
            self.pool.install(|| {
                self.renderer
                    .render(&shot.world, &shot.camera_in_base, shot.seed)
            })
        })
    }
}

/// The head as one ZED 2's pair of sensors (`firmware_stub cell --zed2`): both eyes exposed
/// together when the emulated camera starts a frame, from where the rig is then.
impl LiveSensor for Head {
    fn resolution(&self) -> ZedResolution {
        ZedResolution::Hd
    }

    fn expose(&self) -> (RgbImage, RgbImage) {
        let shot = self.sample();
        self.develop(&shot);
        let r = shot.render.into_inner().expect("developed just now");
        (r.left, r.right)
    }
}

/// Lowers the calling thread's priority to [`RENDER_NICE`]; best effort (a host that refuses
/// leaves it as it was, which costs responsiveness, not correctness).
fn yield_to_links() {
    let tid = nix::unistd::gettid().as_raw() as nix::libc::id_t;
    // SAFETY: setpriority reads its three integer arguments only; on Linux, PRIO_PROCESS with a
    // thread id sets that one thread's nice value.
    let _ = unsafe { nix::libc::setpriority(nix::libc::PRIO_PROCESS, tid, RENDER_NICE) };
}

/// One eye of the head, as a camera's live view.
struct Eye {
    head: Arc<Head>,
    side: Side,
}

impl LiveView for Eye {
    fn expose(&self) -> Exposure {
        let shot = self.head.shot(self.side, Instant::now());
        let (head, side) = (Arc::clone(&self.head), self.side);
        Exposure::new(move || {
            let r = head.develop(&shot);
            let img = match side {
                Side::Left => &r.left,
                Side::Right => &r.right,
            };
            Scene::from_image(img, head.sensor.0, head.sensor.1)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::RenderOptions;
    use drivers::arm::ArmModel;
    use drivers::camera::StereoCalibration;
    use drivers::clock::SimClock;
    use nalgebra::Point3;

    fn head() -> (Arc<Head>, VirtualArm, SimClock) {
        head_at(Mount::EyeInHand(handeye::Transform::from_isometry(
            Isometry3::translation(0.0, 0.1, -0.1),
        )))
    }

    fn head_at(mount: Mount) -> (Arc<Head>, VirtualArm, SimClock) {
        let clock = SimClock::new();
        let arm = VirtualArm::new(ArmModel::default_700mm(), Arc::new(clock.clone()));
        let world = World::single_sphere(Point3::new(0.5, 0.0, 0.4), 0.04);
        let mut cal = StereoCalibration::zed2_hd();
        // A small rig renders fast; the pairing does not depend on the size.
        cal.left.width = 64;
        cal.left.height = 36;
        cal.right.width = 64;
        cal.right.height = 36;
        let renderer = StereoRenderer::new(cal, RenderOptions::default());
        let h = Head::new(
            renderer,
            Arc::new(Mutex::new(world)),
            arm.clone(),
            mount,
            (64, 36),
        )
        .unwrap();
        (h, arm, clock)
    }

    #[test]
    fn triggers_within_the_window_share_one_shot_and_later_ones_do_not() {
        let (h, _arm, _clock) = head();
        let t = Instant::now();
        let l = h.shot(Side::Left, t);
        let r = h.shot(Side::Right, t + Duration::from_millis(10));
        assert!(Arc::ptr_eq(&l, &r), "one pair");
        // The same eye again within the window: its next frame, a new shot.
        let l2 = h.shot(Side::Left, t + Duration::from_millis(20));
        assert!(!Arc::ptr_eq(&l, &l2));
        // The other eye past the window: a new shot too.
        let r2 = h.shot(Side::Right, t + Duration::from_millis(20) + PAIR_WINDOW * 2);
        assert!(!Arc::ptr_eq(&l2, &r2));
    }

    /// Turns J1 by 0.3 rad from home and lets the move end.
    fn pan(arm: &mut VirtualArm, clock: &SimClock) {
        let mut q = arm.model().home;
        q[0] += 0.3;
        let limits = drivers::arm::MotionLimits {
            velocity: 1.0,
            acceleration: 2.0,
        };
        arm.move_joints(&q, limits).unwrap();
        clock.advance(5.0);
    }

    #[test]
    fn a_shot_is_where_the_arm_was_at_the_trigger() {
        let (h, mut arm, clock) = head();
        let before = h.shot(Side::Left, Instant::now()).camera_in_base;
        pan(&mut arm, &clock);
        let later = Instant::now() + PAIR_WINDOW * 2;
        let after = h.shot(Side::Left, later).camera_in_base;
        let flange = arm.state().unwrap().flange;
        assert!((after.translation.vector - before.translation.vector).norm() > 0.05);
        let want = flange * Isometry3::translation(0.0, 0.1, -0.1);
        assert!((after.translation.vector - want.translation.vector).norm() < 1e-12);
    }

    #[test]
    fn a_camera_fixed_in_the_cell_stays_where_it_is_when_the_arm_moves() {
        let fixed = Isometry3::translation(0.08, 0.0, 0.46);
        let (h, mut arm, clock) =
            head_at(Mount::EyeToHand(handeye::Transform::from_isometry(fixed)));
        pan(&mut arm, &clock);
        assert_eq!(h.shot(Side::Left, Instant::now()).camera_in_base, fixed);
    }
}
