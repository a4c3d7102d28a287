//! The emulated ZED 2's video node: the V4L2 ioctls a UVC camera answers (V4L2 UAPI, "Function
//! Reference"), on the state one device shares between its open file handles: the format and frame
//! interval, the controls, the priority (V4L2 UAPI VIDIOC_G_PRIORITY: the kernel's `v4l2_prio_*`
//! rules), the buffer queue of the handle that allocated it and the stream that fills it.
//!
//! Format negotiation follows uvcvideo (`uvc_v4l2_try_format`): any requested pixel format becomes
//! YUYV, the only one the camera has, and the frame size becomes the camera's size that overlaps the
//! request most; S_PARM picks the offered interval nearest the request.

use super::buffers::{Buffer, Memory, Queue, State};
use super::controls::{self, Controls, Kind};
use super::frames;
use super::mcu::Mcu;
use super::xu::VendorUnit;
use drivers::camera::StereoCalibration;
use drivers::camera::files::ZedResolution;
use drivers::camera::zed2::mode::{Mode, frame_rates};
use drivers::camera::zed2::xu::{UVCIOC_CTRL_QUERY, UvcXuControlQuery};
use drivers::crop::Crop;
use image::RgbImage;
use nix::errno::Errno;
use std::collections::HashMap;
use std::os::fd::OwnedFd;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use v4l::v4l_sys as sys;
use v4l::v4l2::vidioc;

/// `v4l2_fourcc('Y', 'U', 'Y', 'V')`.
pub const YUYV: u32 = u32::from_le_bytes(*b"YUYV");
const CAPTURE: u32 = sys::v4l2_buf_type_V4L2_BUF_TYPE_VIDEO_CAPTURE;
const MMAP: u32 = sys::v4l2_memory_V4L2_MEMORY_MMAP;
const MAX_BUFFERS: u32 = 32;

/// `_IOC(dir, 'V', nr, size)` (asm-generic/ioctl.h), for the event ioctls the `v4l` crate lacks.
const fn ioc(dir: u32, nr: u32, size: usize) -> vidioc::_IOC_TYPE {
    ((dir << 30) | ((size as u32) << 16) | ((b'V' as u32) << 8) | nr) as vidioc::_IOC_TYPE
}
const VIDIOC_DQEVENT: vidioc::_IOC_TYPE = ioc(2, 89, size_of::<sys::v4l2_event>());
const VIDIOC_SUBSCRIBE_EVENT: vidioc::_IOC_TYPE =
    ioc(1, 90, size_of::<sys::v4l2_event_subscription>());
/// The requests the node answers (the rest are ENOTTY).
const KNOWN: &[vidioc::_IOC_TYPE] = &[
    vidioc::VIDIOC_QUERYCAP,
    vidioc::VIDIOC_ENUM_FMT,
    vidioc::VIDIOC_ENUM_FRAMESIZES,
    vidioc::VIDIOC_ENUM_FRAMEINTERVALS,
    vidioc::VIDIOC_G_FMT,
    vidioc::VIDIOC_TRY_FMT,
    vidioc::VIDIOC_S_FMT,
    vidioc::VIDIOC_G_PARM,
    vidioc::VIDIOC_S_PARM,
    vidioc::VIDIOC_ENUMINPUT,
    vidioc::VIDIOC_G_INPUT,
    vidioc::VIDIOC_S_INPUT,
    vidioc::VIDIOC_G_PRIORITY,
    vidioc::VIDIOC_S_PRIORITY,
    vidioc::VIDIOC_QUERYCTRL,
    vidioc::VIDIOC_QUERY_EXT_CTRL,
    vidioc::VIDIOC_QUERYMENU,
    VIDIOC_SUBSCRIBE_EVENT,
    VIDIOC_UNSUBSCRIBE_EVENT,
    VIDIOC_DQEVENT,
    vidioc::VIDIOC_G_CTRL,
    vidioc::VIDIOC_S_CTRL,
    vidioc::VIDIOC_G_EXT_CTRLS,
    vidioc::VIDIOC_S_EXT_CTRLS,
    vidioc::VIDIOC_TRY_EXT_CTRLS,
    vidioc::VIDIOC_REQBUFS,
    vidioc::VIDIOC_QUERYBUF,
    vidioc::VIDIOC_QBUF,
    vidioc::VIDIOC_DQBUF,
    vidioc::VIDIOC_STREAMON,
    vidioc::VIDIOC_STREAMOFF,
];
const VIDIOC_UNSUBSCRIBE_EVENT: vidioc::_IOC_TYPE =
    ioc(1, 91, size_of::<sys::v4l2_event_subscription>());
const PAGE: usize = 4096;

/// Which camera is emulated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Product {
    Zed2,
    Zed2i,
}

impl Product {
    pub fn name(self) -> &'static str {
        match self {
            Product::Zed2 => "ZED 2",
            Product::Zed2i => "ZED 2i",
        }
    }
}

/// What the emulated sensors look at.
pub enum Scene {
    /// A still row seen from where `firmware_stub render` looks, rendered once per resolution.
    Still {
        crop: Crop,
        seed: u64,
        /// Per resolution; `None`: the default rig scaled ([`frames::scaled_rig`]).
        calibration:
            Option<Box<dyn Fn(ZedResolution) -> anyhow::Result<StereoCalibration> + Send + Sync>>,
    },
    /// A world that changes (the emulated cell's rig on the arm), exposed anew for every frame.
    Live(Arc<dyn LiveSensor>),
}

/// Both sensors of a camera whose view changes: each frame is exposed at its start and rendered
/// before it is sent, however long that takes (the frame periods meanwhile are lost, as a sensor
/// whose readout is slower than its rate loses them), so a frame never shows the world from
/// before its timestamp.
pub trait LiveSensor: Send + Sync {
    /// The one resolution it renders; a stream at another fails at STREAMON (EIO).
    fn resolution(&self) -> ZedResolution;
    /// What the left and right sensors see now.
    fn expose(&self) -> (RgbImage, RgbImage);
}

/// What a stream thread develops its frames from.
enum Source {
    Still(Arc<(RgbImage, RgbImage)>),
    Live(Arc<dyn LiveSensor>),
}

/// A handle's control-event subscriptions and pending events (V4L2 UAPI VIDIOC_SUBSCRIBE_EVENT,
/// V4L2_EVENT_CTRL; one pending event a control, a newer one replacing it, as the kernel keeps
/// `elems = 1` for control events).
#[derive(Default)]
struct Events {
    subs: Vec<(u32, u32)>,
    queue: std::collections::VecDeque<sys::v4l2_event>,
    sequence: u32,
}

/// A developed frame's resolution and controls version.
type FrameKey = (ZedResolution, u64);

struct Shared {
    events: HashMap<u64, Events>,
    mode: Mode,
    controls: Controls,
    prios: [u32; 4],
    queue: Option<Queue>,
    xu: VendorUnit,
    /// The developed frame of (resolution, controls version).
    frame: Option<(FrameKey, Arc<Vec<u8>>)>,
}

pub struct Device {
    pub product: Product,
    /// Every this-many-th frame is lost on the way (0: none), as a saturated USB link loses them.
    skip_every: u32,
    shared: Mutex<Shared>,
    scene: Scene,
    renders: Mutex<HashMap<ZedResolution, Arc<(RgbImage, RgbImage)>>>,
    /// The sensor MCU, told of every frame start (its frame-sync marks).
    mcu: Arc<Mcu>,
    /// STREAMONs so far, over every queue: a stream thread's generation. Device-wide, because a
    /// queue made by a later REQBUFS (another process, after a close) must not match the
    /// generation of a thread still sleeping out its frame period for the old one.
    streams: std::sync::atomic::AtomicU64,
}

/// One open file handle of the node.
pub struct Handle {
    pub id: u64,
    prio: u32,
    /// The server's end of the descriptor the application holds.
    pub events: Arc<OwnedFd>,
}

fn get<T: Copy>(arg: &[u8]) -> Result<T, Errno> {
    if arg.len() < size_of::<T>() {
        return Err(Errno::EFAULT);
    }
    // SAFETY: `T` is a plain-data V4L2 struct (integers, arrays, unions of integers and raw
    // pointers), valid for any bytes; the length was checked.
    Ok(unsafe { std::ptr::read_unaligned(arg.as_ptr().cast::<T>()) })
}

fn put<T: Copy>(arg: &mut [u8], v: &T) {
    // SAFETY: as in `get`; `arg` holds at least size_of::<T>() bytes (checked by `get` first).
    unsafe { std::ptr::write_unaligned(arg.as_mut_ptr().cast::<T>(), *v) }
}

fn name<const N: usize>(out: &mut [u8; N], s: &str) {
    out.fill(0);
    let n = s.len().min(N - 1);
    out[..n].copy_from_slice(&s.as_bytes()[..n]);
}

fn cname<const N: usize>(out: &mut [std::os::raw::c_char; N], s: &str) {
    let mut b = [0u8; N];
    name(&mut b, s);
    for (o, v) in out.iter_mut().zip(b) {
        *o = v as std::os::raw::c_char;
    }
}

const PRIO_DEFAULT: u32 = sys::v4l2_priority_V4L2_PRIORITY_DEFAULT;

impl Device {
    pub fn new(
        product: Product,
        unique_id: [u8; 6],
        scene: Scene,
        skip_every: u32,
        mcu: Arc<Mcu>,
    ) -> Self {
        Self {
            mcu,
            product,
            skip_every,
            streams: std::sync::atomic::AtomicU64::new(0),
            shared: Mutex::new(Shared {
                events: HashMap::new(),
                mode: Mode {
                    resolution: ZedResolution::Hd,
                    fps: 30,
                },
                controls: Controls::default(),
                prios: [0; 4],
                queue: None,
                xu: VendorUnit::new(unique_id),
                frame: None,
            }),
            scene,
            renders: Mutex::new(HashMap::new()),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Shared> {
        self.shared.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn open(&self, id: u64, events: Arc<OwnedFd>) -> Handle {
        let mut s = self.lock();
        s.prios[PRIO_DEFAULT as usize] += 1;
        s.events.insert(id, Events::default());
        Handle {
            id,
            prio: PRIO_DEFAULT,
            events,
        }
    }

    /// The handle's last close: its priority and, if it owns them, its buffers and stream go.
    pub fn close(&self, h: &Handle) {
        let mut s = self.lock();
        s.prios[h.prio as usize] = s.prios[h.prio as usize].saturating_sub(1);
        s.events.remove(&h.id);
        if s.queue.as_ref().is_some_and(|q| q.owner == h.id) {
            s.queue = None;
        }
    }

    /// The memfd behind the buffer at mmap `offset`, if `len` fits in it.
    pub fn buffer_fd(&self, h: &Handle, offset: u64, len: u64) -> Result<OwnedFd, Errno> {
        let s = self.lock();
        let q = s
            .queue
            .as_ref()
            .filter(|q| q.owner == h.id)
            .ok_or(Errno::EINVAL)?;
        let i = (offset as usize) / q.stride;
        if !(offset as usize).is_multiple_of(q.stride)
            || i >= q.buffers.len()
            || len as usize > q.buffers[i].memory.len
        {
            return Err(Errno::EINVAL);
        }
        q.buffers[i]
            .memory
            .fd
            .try_clone()
            .map_err(|_| Errno::EMFILE)
    }

    /// How many events wait for the handle (what poll's POLLPRI and select's exceptfds report).
    pub fn events_pending(&self, h: &Handle) -> u32 {
        self.lock()
            .events
            .get(&h.id)
            .map_or(0, |e| e.queue.len() as u32)
    }

    /// EBUSY while another handle holds a higher priority (`v4l2_prio_check`).
    fn check_prio(s: &Shared, h: &Handle) -> Result<(), Errno> {
        let max = (1..=3)
            .rev()
            .find(|&p| s.prios[p as usize] > 0)
            .unwrap_or(0);
        if h.prio < max {
            Err(Errno::EBUSY)
        } else {
            Ok(())
        }
    }

    /// EBUSY when another handle owns the buffers (vb2's `vb2_queue_is_busy`).
    fn check_owner(s: &Shared, h: &Handle) -> Result<(), Errno> {
        match &s.queue {
            Some(q) if q.owner != h.id => Err(Errno::EBUSY),
            _ => Ok(()),
        }
    }

    /// One ioctl: `arg` is the argument struct followed by the data it points to (for
    /// UVCIOC_CTRL_QUERY and the extended-control ioctls), both updated in place.
    pub fn ioctl(self: &Arc<Self>, h: &mut Handle, cmd: u32, arg: &mut [u8]) -> Result<(), Errno> {
        let size = ((cmd >> 16) & 0x3fff) as usize;
        if arg.len() < size {
            // No argument (the shim sends none for a NULL pointer): EFAULT for a request this node
            // answers, ENOTTY for any other, as the kernel checks the request before copying.
            let mut probe = vec![0u8; size];
            return match self.ioctl_checked(h, cmd, &mut probe, true) {
                Err(Errno::ENOTTY) => Err(Errno::ENOTTY),
                _ => Err(Errno::EFAULT),
            };
        }
        self.ioctl_checked(h, cmd, arg, false)
    }

    fn ioctl_checked(
        self: &Arc<Self>,
        h: &mut Handle,
        cmd: u32,
        arg: &mut [u8],
        probe: bool,
    ) -> Result<(), Errno> {
        let cmd = cmd as vidioc::_IOC_TYPE;
        if probe {
            return if KNOWN.contains(&cmd) || cmd == UVCIOC_CTRL_QUERY as vidioc::_IOC_TYPE {
                Ok(())
            } else {
                Err(Errno::ENOTTY)
            };
        }
        match cmd {
            vidioc::VIDIOC_QUERYCAP => self.querycap(arg),
            vidioc::VIDIOC_ENUM_FMT => enum_fmt(arg),
            vidioc::VIDIOC_ENUM_FRAMESIZES => enum_framesizes(arg),
            vidioc::VIDIOC_ENUM_FRAMEINTERVALS => enum_frameintervals(arg),
            vidioc::VIDIOC_G_FMT => {
                let mode = self.lock().mode;
                fmt(arg, |_| Ok(mode))
            }
            vidioc::VIDIOC_TRY_FMT => fmt(arg, |f| Ok(nearest_mode(f, self.lock().mode.fps))),
            vidioc::VIDIOC_S_FMT => fmt(arg, |f| {
                let mut s = self.lock();
                Self::check_prio(&s, h)?;
                if s.queue.is_some() {
                    return Err(Errno::EBUSY);
                }
                s.mode = nearest_mode(f, s.mode.fps);
                Ok(s.mode)
            }),
            vidioc::VIDIOC_G_PARM => self.parm(arg, None, h),
            vidioc::VIDIOC_S_PARM => {
                let p: sys::v4l2_streamparm = get(arg)?;
                // SAFETY: the capture member of the union for a capture type (checked in parm).
                let t = unsafe { p.parm.capture.timeperframe };
                self.parm(arg, Some(t), h)
            }
            vidioc::VIDIOC_ENUMINPUT => {
                let mut i: sys::v4l2_input = get(arg)?;
                if i.index != 0 {
                    return Err(Errno::EINVAL);
                }
                let index = i.index;
                // SAFETY: all-zero is a valid v4l2_input.
                i = unsafe { std::mem::zeroed() };
                i.index = index;
                name(&mut i.name, "Camera 1");
                i.type_ = sys::V4L2_INPUT_TYPE_CAMERA;
                put(arg, &i);
                Ok(())
            }
            vidioc::VIDIOC_G_INPUT => {
                put::<u32>(arg, &0);
                Ok(())
            }
            vidioc::VIDIOC_S_INPUT => {
                let i: u32 = get(arg)?;
                Self::check_prio(&self.lock(), h)?;
                if i == 0 { Ok(()) } else { Err(Errno::EINVAL) }
            }
            vidioc::VIDIOC_G_PRIORITY => {
                let s = self.lock();
                let max = (1..=3u32)
                    .rev()
                    .find(|&p| s.prios[p as usize] > 0)
                    .unwrap_or(0);
                put(arg, &max);
                Ok(())
            }
            vidioc::VIDIOC_S_PRIORITY => {
                let p: u32 = get(arg)?;
                let mut s = self.lock();
                if !(1..=3).contains(&p) {
                    return Err(Errno::EINVAL);
                }
                Self::check_prio(&s, h)?;
                s.prios[h.prio as usize] -= 1;
                s.prios[p as usize] += 1;
                h.prio = p;
                Ok(())
            }
            vidioc::VIDIOC_QUERYCTRL => queryctrl(arg),
            vidioc::VIDIOC_QUERY_EXT_CTRL => query_ext_ctrl(arg),
            vidioc::VIDIOC_QUERYMENU => Err(Errno::EINVAL),
            VIDIOC_SUBSCRIBE_EVENT | VIDIOC_UNSUBSCRIBE_EVENT => {
                let sub: sys::v4l2_event_subscription = get(arg)?;
                let mut s = self.lock();
                let subscribe = cmd == VIDIOC_SUBSCRIBE_EVENT;
                if sub.type_ == sys::V4L2_EVENT_ALL && !subscribe {
                    if let Some(e) = s.events.get_mut(&h.id) {
                        *e = Events::default();
                    }
                    return Ok(());
                }
                if sub.type_ != sys::V4L2_EVENT_CTRL {
                    return Err(Errno::EINVAL);
                }
                let d = controls::desc(sub.id).ok_or(Errno::EINVAL)?;
                let value = s.controls.get(d.id).unwrap_or(0);
                let e = s.events.get_mut(&h.id).ok_or(Errno::EINVAL)?;
                e.subs.retain(|(id, _)| *id != sub.id);
                e.queue.retain(|ev| ev.id != sub.id);
                if subscribe {
                    e.subs.push((sub.id, sub.flags));
                    if sub.flags & sys::V4L2_EVENT_SUB_FL_SEND_INITIAL != 0 && d.kind != Kind::Class
                    {
                        e.queue.push_back(ctrl_event(
                            d,
                            value,
                            sys::V4L2_EVENT_CTRL_CH_VALUE | sys::V4L2_EVENT_CTRL_CH_FLAGS,
                        ));
                    }
                }
                Ok(())
            }
            VIDIOC_DQEVENT => {
                let mut s = self.lock();
                let e = s.events.get_mut(&h.id).ok_or(Errno::ENOENT)?;
                let mut ev = e.queue.pop_front().ok_or(Errno::ENOENT)?;
                ev.pending = e.queue.len() as u32;
                ev.sequence = e.sequence;
                e.sequence = e.sequence.wrapping_add(1);
                let now = super::buffers::timeval_of(drivers::camera::zed2::sensors::monotonic_s());
                ev.timestamp = sys::timespec {
                    tv_sec: now.tv_sec,
                    tv_nsec: now.tv_usec * 1000,
                };
                put(arg, &ev);
                Ok(())
            }
            vidioc::VIDIOC_G_CTRL => {
                let mut c: sys::v4l2_control = get(arg)?;
                if controls::desc(c.id).is_some_and(|d| d.kind == Kind::Class) {
                    return Err(Errno::EACCES);
                }
                c.value = self.lock().controls.get(c.id).ok_or(Errno::EINVAL)?;
                put(arg, &c);
                Ok(())
            }
            vidioc::VIDIOC_S_CTRL => {
                let mut c: sys::v4l2_control = get(arg)?;
                if controls::desc(c.id).is_some_and(|d| d.kind == Kind::Class) {
                    return Err(Errno::EACCES);
                }
                let v = Controls::validate(c.id, i64::from(c.value)).ok_or(Errno::EINVAL)?;
                let mut s = self.lock();
                Self::check_prio(&s, h)?;
                let changed = s.controls.set(c.id, v);
                notify(&mut s, h.id, &changed);
                c.value = v;
                put(arg, &c);
                Ok(())
            }
            vidioc::VIDIOC_G_EXT_CTRLS
            | vidioc::VIDIOC_S_EXT_CTRLS
            | vidioc::VIDIOC_TRY_EXT_CTRLS => self.ext_ctrls(cmd, arg, h),
            vidioc::VIDIOC_REQBUFS => self.reqbufs(arg, h),
            vidioc::VIDIOC_QUERYBUF => self.buffer_op(arg, h, BufOp::Query),
            vidioc::VIDIOC_QBUF => self.buffer_op(arg, h, BufOp::Queue),
            vidioc::VIDIOC_DQBUF => self.buffer_op(arg, h, BufOp::Dequeue),
            vidioc::VIDIOC_STREAMON => self.streamon(arg, h),
            vidioc::VIDIOC_STREAMOFF => {
                let t: u32 = get(arg)?;
                if t != CAPTURE {
                    return Err(Errno::EINVAL);
                }
                let mut s = self.lock();
                Self::check_prio(&s, h)?;
                Self::check_owner(&s, h)?;
                if let Some(q) = s.queue.as_mut() {
                    q.stop();
                }
                Ok(())
            }
            c if c == UVCIOC_CTRL_QUERY as vidioc::_IOC_TYPE => {
                let q: UvcXuControlQuery = get(arg)?;
                let data = &mut arg[size_of::<UvcXuControlQuery>()..];
                if data.len() != usize::from(q.size) {
                    return Err(Errno::EFAULT);
                }
                self.lock().xu.query(q.unit, q.selector, q.query, data)
            }
            _ => Err(Errno::ENOTTY),
        }
    }

    fn querycap(&self, arg: &mut [u8]) -> Result<(), Errno> {
        // SAFETY: all-zero is a valid v4l2_capability.
        let mut c: sys::v4l2_capability = unsafe { std::mem::zeroed() };
        name(&mut c.driver, "uvcvideo");
        name(&mut c.card, self.product.name());
        name(&mut c.bus_info, "usb-0000:00:14.0-1.1");
        c.version = kernel_version();
        c.device_caps =
            sys::V4L2_CAP_VIDEO_CAPTURE | sys::V4L2_CAP_STREAMING | sys::V4L2_CAP_EXT_PIX_FORMAT;
        c.capabilities = c.device_caps | sys::V4L2_CAP_DEVICE_CAPS;
        put(arg, &c);
        Ok(())
    }

    fn parm(&self, arg: &mut [u8], set: Option<sys::v4l2_fract>, h: &Handle) -> Result<(), Errno> {
        let mut p: sys::v4l2_streamparm = get(arg)?;
        if p.type_ != CAPTURE {
            return Err(Errno::EINVAL);
        }
        let mut s = self.lock();
        if let Some(t) = set {
            Self::check_prio(&s, h)?;
            if s.queue.as_ref().is_some_and(|q| q.streaming) {
                return Err(Errno::EBUSY);
            }
            let rates = frame_rates(s.mode.resolution);
            // 0/0 or a zero numerator or denominator asks for the default (the highest rate).
            s.mode.fps = if t.numerator == 0 || t.denominator == 0 {
                rates[0]
            } else {
                let want = f64::from(t.denominator) / f64::from(t.numerator);
                *rates
                    .iter()
                    .min_by(|a, b| {
                        (f64::from(**a) - want)
                            .abs()
                            .total_cmp(&(f64::from(**b) - want).abs())
                    })
                    .unwrap_or(&rates[0])
            };
        }
        // SAFETY: all-zero is a valid v4l2_streamparm.
        p = unsafe { std::mem::zeroed() };
        p.type_ = CAPTURE;
        p.parm.capture = sys::v4l2_captureparm {
            capability: sys::V4L2_CAP_TIMEPERFRAME,
            capturemode: 0,
            timeperframe: sys::v4l2_fract {
                numerator: 1,
                denominator: s.mode.fps,
            },
            extendedmode: 0,
            readbuffers: 0,
            reserved: [0; 4],
        };
        put(arg, &p);
        Ok(())
    }

    fn ext_ctrls(&self, cmd: vidioc::_IOC_TYPE, arg: &mut [u8], h: &Handle) -> Result<(), Errno> {
        let mut c: sys::v4l2_ext_controls = get(arg)?;
        let head = size_of::<sys::v4l2_ext_controls>();
        let each = size_of::<sys::v4l2_ext_control>();
        let count = c.count as usize;
        if arg.len() != head + count * each {
            return Err(Errno::EFAULT);
        }
        // SAFETY: the union's `which` member (every member is a u32).
        let which = unsafe { c.__bindgen_anon_1.which };
        let class_ok = |id: u32| {
            which == sys::V4L2_CTRL_WHICH_CUR_VAL
                || which == sys::V4L2_CTRL_WHICH_DEF_VAL
                || (which & 0x0fff_0000) == (id & 0x0fff_0000)
        };
        if which != sys::V4L2_CTRL_WHICH_CUR_VAL
            && which != sys::V4L2_CTRL_WHICH_DEF_VAL
            && which != sys::V4L2_CTRL_CLASS_USER
            && which != sys::V4L2_CTRL_WHICH_REQUEST_VAL
        {
            // Another class: none of its controls exist here.
            if count > 0 {
                c.error_idx = count as u32;
                put(arg, &c);
                return Err(Errno::EINVAL);
            }
        }
        if which == sys::V4L2_CTRL_WHICH_REQUEST_VAL {
            c.error_idx = count as u32;
            put(arg, &c);
            return Err(Errno::EINVAL);
        }
        let is_get = cmd == vidioc::VIDIOC_G_EXT_CTRLS;
        if which == sys::V4L2_CTRL_WHICH_DEF_VAL && !is_get {
            c.error_idx = count as u32;
            put(arg, &c);
            return Err(Errno::EINVAL);
        }
        let mut s = self.lock();
        if cmd == vidioc::VIDIOC_S_EXT_CTRLS
            && count > 0
            && let Err(e) = Self::check_prio(&s, h)
        {
            c.error_idx = count as u32;
            put(arg, &c);
            return Err(e);
        }
        // Validate first: nothing changes unless every control is good (V4L2 UAPI VIDIOC_G_EXT_CTRLS:
        // error_idx is `count` for an error found before the hardware was touched, except for TRY).
        let mut values = Vec::with_capacity(count);
        for i in 0..count {
            let mut e: sys::v4l2_ext_control = get(&arg[head + i * each..])?;
            let bad = |c: &mut sys::v4l2_ext_controls| {
                c.error_idx = if is_get || cmd == vidioc::VIDIOC_S_EXT_CTRLS {
                    count as u32
                } else {
                    i as u32
                };
            };
            let Some(d) = controls::desc(e.id).filter(|_| class_ok(e.id)) else {
                bad(&mut c);
                put(arg, &c);
                return Err(Errno::EINVAL);
            };
            if d.kind == Kind::Class {
                // The class control is both read-only and write-only.
                bad(&mut c);
                put(arg, &c);
                return Err(Errno::EACCES);
            }
            if is_get {
                // SAFETY: integer controls use the `value` member.
                e.__bindgen_anon_1.value = if which == sys::V4L2_CTRL_WHICH_DEF_VAL {
                    d.default
                } else {
                    s.controls.get(e.id).unwrap_or(d.default)
                };
                put(&mut arg[head + i * each..], &e);
            } else {
                // SAFETY: as above.
                let v = unsafe { e.__bindgen_anon_1.value };
                let v = Controls::validate(e.id, i64::from(v)).ok_or(Errno::EINVAL)?;
                e.__bindgen_anon_1.value = v;
                put(&mut arg[head + i * each..], &e);
                values.push((e.id, v));
            }
        }
        if cmd == vidioc::VIDIOC_S_EXT_CTRLS {
            for (id, v) in values {
                let changed = s.controls.set(id, v);
                notify(&mut s, h.id, &changed);
            }
        }
        Ok(())
    }

    fn reqbufs(&self, arg: &mut [u8], h: &Handle) -> Result<(), Errno> {
        let mut r: sys::v4l2_requestbuffers = get(arg)?;
        if r.type_ != CAPTURE {
            return Err(Errno::EINVAL);
        }
        r.capabilities = sys::V4L2_BUF_CAP_SUPPORTS_MMAP | sys::V4L2_BUF_CAP_SUPPORTS_ORPHANED_BUFS;
        r.flags = 0;
        if r.memory != MMAP {
            put(arg, &r);
            return Err(Errno::EINVAL);
        }
        let mut s = self.lock();
        Self::check_prio(&s, h)?;
        Self::check_owner(&s, h)?;
        s.queue = None;
        if r.count > 0 {
            let (w, hgt) = s.mode.frame_size();
            let size = (2 * w * hgt) as usize;
            let stride = size.div_ceil(PAGE) * PAGE;
            let count = r.count.min(MAX_BUFFERS);
            let mut buffers = Vec::new();
            for _ in 0..count {
                buffers.push(Buffer {
                    memory: Memory::new(stride).map_err(|_| Errno::ENOMEM)?,
                    state: State::Dequeued,
                    bytesused: 0,
                    sequence: 0,
                    timestamp: libc::timeval {
                        tv_sec: 0,
                        tv_usec: 0,
                    },
                });
            }
            r.count = count;
            s.queue = Some(Queue {
                owner: h.id,
                buffers,
                size,
                stride,
                queued: Default::default(),
                done: Default::default(),
                streaming: false,
                sequence: 0,
                generation: 0,
                events: h.events.clone(),
            });
        }
        put(arg, &r);
        Ok(())
    }

    fn buffer_op(&self, arg: &mut [u8], h: &Handle, op: BufOp) -> Result<(), Errno> {
        let mut b: sys::v4l2_buffer = get(arg)?;
        if b.type_ != CAPTURE {
            return Err(Errno::EINVAL);
        }
        let mut s = self.lock();
        if op != BufOp::Query {
            Self::check_owner(&s, h)?;
        }
        let q = s.queue.as_mut().ok_or(Errno::EINVAL)?;
        let i = match op {
            BufOp::Query | BufOp::Queue => {
                if b.index as usize >= q.buffers.len() {
                    return Err(Errno::EINVAL);
                }
                if op == BufOp::Queue {
                    if b.memory != MMAP || q.buffers[b.index as usize].state != State::Dequeued {
                        return Err(Errno::EINVAL);
                    }
                    q.buffers[b.index as usize].state = State::Queued;
                    q.queued.push_back(b.index as usize);
                }
                b.index as usize
            }
            BufOp::Dequeue => {
                if b.memory != MMAP || !q.streaming {
                    return Err(Errno::EINVAL);
                }
                let i = q.done.pop_front().ok_or(Errno::EAGAIN)?;
                q.buffers[i].state = State::Dequeued;
                i
            }
        };
        let buf = &q.buffers[i];
        // SAFETY: all-zero is a valid v4l2_buffer.
        let mut out: sys::v4l2_buffer = unsafe { std::mem::zeroed() };
        out.index = i as u32;
        out.type_ = CAPTURE;
        out.memory = MMAP;
        out.m.offset = (i * q.stride) as u32;
        out.length = q.size as u32;
        out.field = sys::v4l2_field_V4L2_FIELD_NONE;
        out.flags = sys::V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC
            | sys::V4L2_BUF_FLAG_TSTAMP_SRC_SOE
            | match buf.state {
                State::Queued => sys::V4L2_BUF_FLAG_QUEUED,
                State::Done => sys::V4L2_BUF_FLAG_DONE,
                State::Dequeued => 0,
            };
        if op == BufOp::Dequeue || buf.state == State::Done {
            out.bytesused = buf.bytesused;
            out.sequence = buf.sequence;
            out.timestamp = sys::timeval {
                tv_sec: buf.timestamp.tv_sec,
                tv_usec: buf.timestamp.tv_usec,
            };
        }
        b = out;
        put(arg, &b);
        Ok(())
    }

    fn streamon(self: &Arc<Self>, arg: &mut [u8], h: &Handle) -> Result<(), Errno> {
        let t: u32 = get(arg)?;
        if t != CAPTURE {
            return Err(Errno::EINVAL);
        }
        let mode = {
            let s = self.lock();
            Self::check_prio(&s, h)?;
            Self::check_owner(&s, h)?;
            let q = s.queue.as_ref().ok_or(Errno::EINVAL)?;
            if q.streaming {
                return Ok(());
            }
            s.mode
        };
        // Rendering takes a while: outside the device's lock, so that other handles are answered.
        self.source(mode.resolution).map_err(|_| Errno::EIO)?;
        let mut s = self.lock();
        let q = s
            .queue
            .as_mut()
            .filter(|q| q.owner == h.id)
            .ok_or(Errno::EINVAL)?;
        q.streaming = true;
        q.sequence = 0;
        let generation = 1 + self
            .streams
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        q.generation = generation;
        let dev = Arc::clone(self);
        std::thread::Builder::new()
            .name("zed2-stream".into())
            .spawn(move || dev.stream(generation, mode))
            .map_err(|_| Errno::ENOMEM)?;
        Ok(())
    }

    /// The frames' source at `res`: the still row's render (made once), or the live sensor.
    fn source(&self, res: ZedResolution) -> anyhow::Result<Source> {
        let (crop, seed, calibration) = match &self.scene {
            Scene::Live(sensor) => {
                anyhow::ensure!(
                    sensor.resolution() == res,
                    "the live sensor renders {}, not {}",
                    sensor.resolution().tag(),
                    res.tag()
                );
                return Ok(Source::Live(Arc::clone(sensor)));
            }
            Scene::Still {
                crop,
                seed,
                calibration,
            } => (*crop, *seed, calibration),
        };
        let mut renders = self.renders.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(r) = renders.get(&res) {
            return Ok(Source::Still(r.clone()));
        }
        let rig = match calibration {
            Some(f) => f(res)?,
            None => frames::scaled_rig(res),
        };
        let r = Arc::new(frames::render(crop, seed, rig)?);
        renders.insert(res, r.clone());
        Ok(Source::Still(r))
    }

    /// The sensor: one frame every frame period from STREAMON on. A frame finds the oldest queued
    /// buffer or is lost (no buffer queued, or the emulator woke too late for it); either way the
    /// frame sequence counts it, as V4L2 asks (VIDIOC_DQBUF `sequence`: gaps are lost frames).
    fn stream(self: Arc<Self>, generation: u64, mode: Mode) {
        let period = Duration::from_secs_f64(1.0 / f64::from(mode.fps));
        let Ok(source) = self.source(mode.resolution) else {
            return;
        };
        let eye_width = mode.resolution.size().0 as usize;
        let mut next = Instant::now() + period;
        loop {
            if let Some(wait) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            // The frame starts: its timestamp, and the MCU's frame-sync mark.
            let started = self.mcu.frame_started();
            // Developing (and a live render) takes a while: outside the device's lock, so that the
            // other handles and threads are answered meanwhile (v4l2-compliance's blocking-wait
            // test wants STREAMOFF from one thread within 250 ms while another waits in DQBUF).
            let base = match &source {
                Source::Still(render) => {
                    let cached = {
                        let s = self.lock();
                        let key = (mode.resolution, s.controls.version);
                        match &s.frame {
                            Some((k, f)) if *k == key => Ok(f.clone()),
                            _ => Err((key, s.controls.look())),
                        }
                    };
                    Some(match cached {
                        Ok(f) => f,
                        Err((key, look)) => {
                            let f = Arc::new(frames::develop(&render.0, &render.1, &look));
                            self.lock().frame = Some((key, f.clone()));
                            f
                        }
                    })
                }
                Source::Live(sensor) => {
                    // A frame no buffer waits for is lost anyway: not rendered.
                    let look = {
                        let s = self.lock();
                        let waiting = s.queue.as_ref().is_some_and(|q| {
                            q.streaming && q.generation == generation && !q.queued.is_empty()
                        });
                        waiting.then(|| s.controls.look())
                    };
                    look.map(|look| {
                        let (left, right) = sensor.expose();
                        Arc::new(frames::develop(&left, &right, &look))
                    })
                }
            };
            let mut s = self.lock();
            let Some(q) = s
                .queue
                .as_mut()
                .filter(|q| q.streaming && q.generation == generation)
            else {
                return;
            };
            let seq = q.sequence;
            let skipped = self.skip_every > 0 && seq % self.skip_every == self.skip_every - 1;
            if let Some(base) = base.filter(|_| !skipped) {
                q.deliver(&base, seq, super::buffers::timeval_of(started), |f| {
                    frames::stamp(f, eye_width, seq)
                });
            }
            q.sequence = q.sequence.wrapping_add(1);
            next += period;
            // Frame periods that passed while this thread was not running are frames lost.
            let now = Instant::now();
            while next + period < now {
                q.sequence = q.sequence.wrapping_add(1);
                next += period;
            }
        }
    }
}

fn ctrl_event(d: &controls::Desc, value: i32, changes: u32) -> sys::v4l2_event {
    // SAFETY: all-zero is a valid v4l2_event.
    let mut ev: sys::v4l2_event = unsafe { std::mem::zeroed() };
    ev.type_ = sys::V4L2_EVENT_CTRL;
    ev.id = d.id;
    let (t, flags) = ctrl_type(d);
    let mut ctrl = sys::v4l2_event_ctrl {
        changes,
        type_: t,
        // SAFETY: all-zero is a valid value union.
        __bindgen_anon_1: unsafe { std::mem::zeroed() },
        flags,
        minimum: d.min,
        maximum: d.max,
        step: d.step,
        default_value: d.default,
    };
    ctrl.__bindgen_anon_1.value = value;
    ev.u.ctrl = ctrl;
    ev
}

/// Queues a value-change event of each of `changed` for every handle subscribed to it, except the
/// one that made the change unless it asked for that (V4L2_EVENT_SUB_FL_ALLOW_FEEDBACK).
fn notify(s: &mut Shared, changer: u64, changed: &[u32]) {
    for &id in changed {
        let (Some(d), Some(value)) = (controls::desc(id), s.controls.get(id)) else {
            continue;
        };
        for (&hid, e) in s.events.iter_mut() {
            let Some(&(_, flags)) = e.subs.iter().find(|(sid, _)| *sid == id) else {
                continue;
            };
            if hid == changer && flags & sys::V4L2_EVENT_SUB_FL_ALLOW_FEEDBACK == 0 {
                continue;
            }
            e.queue.retain(|ev| ev.id != id);
            e.queue
                .push_back(ctrl_event(d, value, sys::V4L2_EVENT_CTRL_CH_VALUE));
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum BufOp {
    Query,
    Queue,
    Dequeue,
}

fn kernel_version() -> u32 {
    // SAFETY: uname fills the struct; its release is a NUL-terminated string.
    let release = unsafe {
        let mut u: libc::utsname = std::mem::zeroed();
        libc::uname(&mut u);
        std::ffi::CStr::from_ptr(u.release.as_ptr())
            .to_string_lossy()
            .into_owned()
    };
    let mut parts = release
        .split(|c: char| !c.is_ascii_digit())
        .filter_map(|p| p.parse::<u32>().ok());
    let (a, b, c) = (
        parts.next().unwrap_or(0),
        parts.next().unwrap_or(0),
        parts.next().unwrap_or(0),
    );
    (a << 16) | (b.min(255) << 8) | c.min(255)
}

fn enum_fmt(arg: &mut [u8]) -> Result<(), Errno> {
    let mut f: sys::v4l2_fmtdesc = get(arg)?;
    if f.type_ != CAPTURE || f.index != 0 {
        return Err(Errno::EINVAL);
    }
    f.flags = 0;
    name(&mut f.description, "YUYV 4:2:2");
    f.pixelformat = YUYV;
    f.mbus_code = 0;
    f.reserved = [0; 3];
    put(arg, &f);
    Ok(())
}

fn enum_framesizes(arg: &mut [u8]) -> Result<(), Errno> {
    let mut f: sys::v4l2_frmsizeenum = get(arg)?;
    let res = ZedResolution::ALL
        .get(f.index as usize)
        .ok_or(Errno::EINVAL)?;
    if f.pixel_format != YUYV {
        return Err(Errno::EINVAL);
    }
    let (w, h) = Mode {
        resolution: *res,
        fps: 15,
    }
    .frame_size();
    f.type_ = sys::v4l2_frmsizetypes_V4L2_FRMSIZE_TYPE_DISCRETE;
    f.__bindgen_anon_1.discrete = sys::v4l2_frmsize_discrete {
        width: w,
        height: h,
    };
    f.reserved = [0; 2];
    put(arg, &f);
    Ok(())
}

fn resolution_of(w: u32, h: u32) -> Option<ZedResolution> {
    ZedResolution::ALL
        .into_iter()
        .find(|r| (2 * r.size().0, r.size().1) == (w, h))
}

fn enum_frameintervals(arg: &mut [u8]) -> Result<(), Errno> {
    let mut f: sys::v4l2_frmivalenum = get(arg)?;
    if f.pixel_format != YUYV {
        return Err(Errno::EINVAL);
    }
    let res = resolution_of(f.width, f.height).ok_or(Errno::EINVAL)?;
    let fps = *frame_rates(res)
        .get(f.index as usize)
        .ok_or(Errno::EINVAL)?;
    f.type_ = sys::v4l2_frmivaltypes_V4L2_FRMIVAL_TYPE_DISCRETE;
    f.__bindgen_anon_1.discrete = sys::v4l2_fract {
        numerator: 1,
        denominator: fps,
    };
    f.reserved = [0; 2];
    put(arg, &f);
    Ok(())
}

/// The camera's frame size that overlaps `w` x `h` most (uvcvideo's choice), at the rate nearest
/// `fps` it has there.
fn nearest_mode(f: &sys::v4l2_pix_format, fps: u32) -> Mode {
    let overlap = |r: ZedResolution| {
        let (w, h) = (2 * r.size().0, r.size().1);
        let d = u64::from(w.min(f.width)) * u64::from(h.min(f.height));
        // Ties (a request smaller than every size): the smallest frame.
        (d, std::cmp::Reverse(u64::from(w) * u64::from(h)))
    };
    let resolution = ZedResolution::ALL
        .into_iter()
        .max_by_key(|&r| overlap(r))
        .unwrap_or(ZedResolution::Hd);
    let rates = frame_rates(resolution);
    let fps = *rates
        .iter()
        .min_by_key(|r| r.abs_diff(fps))
        .unwrap_or(&rates[0]);
    Mode { resolution, fps }
}

/// G_FMT, TRY_FMT and S_FMT: `choose` maps the request to the mode, which is written back.
fn fmt(
    arg: &mut [u8],
    choose: impl FnOnce(&sys::v4l2_pix_format) -> Result<Mode, Errno>,
) -> Result<(), Errno> {
    let mut f: sys::v4l2_format = get(arg)?;
    if f.type_ != CAPTURE {
        return Err(Errno::EINVAL);
    }
    // SAFETY: the pix member for a capture type.
    let want = unsafe { f.fmt.pix };
    let mode = choose(&want)?;
    let (w, h) = mode.frame_size();
    // SAFETY: all-zero is a valid format union.
    f.fmt = unsafe { std::mem::zeroed() };
    f.fmt.pix = sys::v4l2_pix_format {
        width: w,
        height: h,
        pixelformat: YUYV,
        field: sys::v4l2_field_V4L2_FIELD_NONE,
        bytesperline: 2 * w,
        sizeimage: 2 * w * h,
        colorspace: sys::v4l2_colorspace_V4L2_COLORSPACE_SRGB,
        priv_: sys::V4L2_PIX_FMT_PRIV_MAGIC,
        flags: 0,
        __bindgen_anon_1: unsafe { std::mem::zeroed() },
        quantization: 0,
        xfer_func: 0,
    };
    put(arg, &f);
    Ok(())
}

fn queryctrl(arg: &mut [u8]) -> Result<(), Errno> {
    let mut q: sys::v4l2_queryctrl = get(arg)?;
    let d = find_ctrl(q.id)?;
    // SAFETY: all-zero is a valid v4l2_queryctrl.
    q = unsafe { std::mem::zeroed() };
    q.id = d.id;
    name(&mut q.name, d.name);
    let (t, flags) = ctrl_type(d);
    q.type_ = t;
    q.flags = flags;
    q.minimum = d.min;
    q.maximum = d.max;
    q.step = d.step;
    q.default_value = d.default;
    put(arg, &q);
    Ok(())
}

fn query_ext_ctrl(arg: &mut [u8]) -> Result<(), Errno> {
    let mut q: sys::v4l2_query_ext_ctrl = get(arg)?;
    let d = find_ctrl(q.id)?;
    // SAFETY: all-zero is a valid v4l2_query_ext_ctrl.
    q = unsafe { std::mem::zeroed() };
    q.id = d.id;
    cname(&mut q.name, d.name);
    let (t, flags) = ctrl_type(d);
    q.type_ = t;
    q.flags = flags;
    q.minimum = i64::from(d.min);
    q.maximum = i64::from(d.max);
    q.step = d.step as u64;
    q.default_value = i64::from(d.default);
    q.elem_size = if d.kind == Kind::Class { 0 } else { 4 };
    q.elems = 1;
    put(arg, &q);
    Ok(())
}

/// The control `id` asks for, following V4L2_CTRL_FLAG_NEXT_CTRL (and NEXT_COMPOUND, of which
/// there are none).
fn find_ctrl(id: u32) -> Result<&'static controls::Desc, Errno> {
    let next = sys::V4L2_CTRL_FLAG_NEXT_CTRL | sys::V4L2_CTRL_FLAG_NEXT_COMPOUND;
    if id & next != 0 {
        if id & sys::V4L2_CTRL_FLAG_NEXT_CTRL == 0 {
            return Err(Errno::EINVAL);
        }
        controls::next_after(id & !next).ok_or(Errno::EINVAL)
    } else {
        controls::desc(id).ok_or(Errno::EINVAL)
    }
}

fn ctrl_type(d: &controls::Desc) -> (u32, u32) {
    match d.kind {
        Kind::Integer => (sys::v4l2_ctrl_type_V4L2_CTRL_TYPE_INTEGER, 0),
        Kind::Boolean => (sys::v4l2_ctrl_type_V4L2_CTRL_TYPE_BOOLEAN, 0),
        Kind::Class => (
            sys::v4l2_ctrl_type_V4L2_CTRL_TYPE_CTRL_CLASS,
            sys::V4L2_CTRL_FLAG_READ_ONLY | sys::V4L2_CTRL_FLAG_WRITE_ONLY,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::camera::zed2::sensors::monotonic_s;
    use nix::sys::socket::{AddressFamily, SockFlag, SockType, socketpair};

    /// A device at VGA@30 (the smallest frame, so that a frame is quick to develop).
    fn device(scene: Scene) -> Arc<Device> {
        let mcu = Arc::new(Mcu::new(Product::Zed2, 0x1523, None));
        Arc::new(Device::new(Product::Zed2, [0; 6], scene, 0, mcu))
    }

    fn still() -> Scene {
        Scene::Still {
            crop: Crop::Tomato,
            seed: 7,
            calibration: None,
        }
    }

    /// One request on `h` with `v` as its argument, answered in place.
    fn ioctl<T: Copy>(dev: &Arc<Device>, h: &mut Handle, cmd: vidioc::_IOC_TYPE, v: &mut T) {
        let mut arg = vec![0u8; size_of::<T>()];
        put(&mut arg, v);
        dev.ioctl(h, cmd as u32, &mut arg)
            .unwrap_or_else(|e| panic!("ioctl {cmd:#x}: {e}"));
        *v = get(&arg).unwrap();
    }

    /// A client: a handle (the application's end of its descriptor kept with it) with `n`
    /// buffers queued and the stream on, at VGA@30.
    struct Client {
        h: Handle,
        _app: OwnedFd,
    }

    fn buffer(index: u32) -> sys::v4l2_buffer {
        // SAFETY: all-zero is a valid v4l2_buffer.
        let mut b: sys::v4l2_buffer = unsafe { std::mem::zeroed() };
        b.type_ = CAPTURE;
        b.memory = MMAP;
        b.index = index;
        b
    }

    fn stream(dev: &Arc<Device>, id: u64, n: u32) -> Client {
        let (app, ours) = socketpair(
            AddressFamily::Unix,
            SockType::SeqPacket,
            None,
            SockFlag::SOCK_CLOEXEC,
        )
        .unwrap();
        let mut h = dev.open(id, Arc::new(ours));
        // SAFETY: all-zero is a valid v4l2_format.
        let mut f: sys::v4l2_format = unsafe { std::mem::zeroed() };
        f.type_ = CAPTURE;
        let (w, hgt) = ZedResolution::Vga.size();
        f.fmt.pix.width = 2 * w;
        f.fmt.pix.height = hgt;
        f.fmt.pix.pixelformat = YUYV;
        ioctl(dev, &mut h, vidioc::VIDIOC_S_FMT, &mut f);
        // SAFETY: all-zero is a valid v4l2_requestbuffers.
        let mut r: sys::v4l2_requestbuffers = unsafe { std::mem::zeroed() };
        r.type_ = CAPTURE;
        r.memory = MMAP;
        r.count = n;
        ioctl(dev, &mut h, vidioc::VIDIOC_REQBUFS, &mut r);
        for i in 0..n {
            ioctl(dev, &mut h, vidioc::VIDIOC_QBUF, &mut buffer(i));
        }
        let mut t = CAPTURE;
        ioctl(dev, &mut h, vidioc::VIDIOC_STREAMON, &mut t);
        Client { h, _app: app }
    }

    /// The next filled buffer, waiting for it; queued again at once. Its timestamp (s).
    fn next(dev: &Arc<Device>, c: &mut Client) -> f64 {
        loop {
            let mut b = buffer(0);
            let mut arg = vec![0u8; size_of::<sys::v4l2_buffer>()];
            put(&mut arg, &b);
            match dev.ioctl(&mut c.h, vidioc::VIDIOC_DQBUF as u32, &mut arg) {
                Ok(()) => {
                    b = get(&arg).unwrap();
                    let stamp = b.timestamp.tv_sec as f64 + b.timestamp.tv_usec as f64 * 1e-6;
                    ioctl(dev, &mut c.h, vidioc::VIDIOC_QBUF, &mut buffer(b.index));
                    return stamp;
                }
                Err(Errno::EAGAIN) => std::thread::sleep(Duration::from_millis(2)),
                Err(e) => panic!("DQBUF: {e}"),
            }
        }
    }

    /// The regression of 9c027cb: a client that closes and a second that streams within one
    /// frame period of its last frame. The first client's stream thread is still asleep for its
    /// next frame then; before the fix the second queue started at the same generation and that
    /// thread took it as its own, so two threads delivered into it (60 frames a second at 30).
    /// Counted on the frames' own stamps: one thread's frames over one second number at most
    /// 30 + 2 however late its wake-ups (each is scheduled a period after the last), two
    /// threads' about 60.
    #[test]
    fn a_second_client_right_after_a_first_gets_one_stream_at_the_rate() {
        let dev = device(still());
        let mut first = stream(&dev, 1, 4);
        next(&dev, &mut first);
        dev.close(&first.h);
        let mut second = stream(&dev, 2, 4);
        let t0 = next(&dev, &mut second);
        let mut frames = 1;
        loop {
            let t = next(&dev, &mut second);
            if t >= t0 + 1.0 {
                break;
            }
            frames += 1;
        }
        println!("the second client: {frames} frames in one second at 30 fps");
        assert!(frames <= 32, "{frames} frames in one second at 30 fps");
        // Not a stream that stalled instead.
        assert!(frames >= 2, "{frames} frames in one second at 30 fps");
    }

    /// A live sensor that notes when each exposure starts and renders black at VGA.
    #[derive(Default)]
    struct Noting {
        exposed: Mutex<Vec<f64>>,
    }

    impl LiveSensor for Noting {
        fn resolution(&self) -> ZedResolution {
            ZedResolution::Vga
        }

        fn expose(&self) -> (RgbImage, RgbImage) {
            self.exposed.lock().unwrap().push(monotonic_s());
            // Slower than the frame rate, as the cell's renders are.
            std::thread::sleep(Duration::from_millis(80));
            let (w, h) = ZedResolution::Vga.size();
            (RgbImage::new(w, h), RgbImage::new(w, h))
        }
    }

    #[test]
    fn a_live_frame_is_exposed_after_its_stamp_and_only_for_a_buffer_that_waits() {
        let sensor = Arc::new(Noting::default());
        let dev = device(Scene::Live(sensor.clone()));
        // One buffer: each exposure is delivered before the next one can start.
        let mut c = stream(&dev, 1, 1);
        let stamps: Vec<f64> = (0..5).map(|_| next(&dev, &mut c)).collect();
        // The fifth frame's buffer is queued again: at most one more exposure began since.
        let exposed = sensor.exposed.lock().unwrap().clone();
        assert!(
            exposed.len() == 5 || exposed.len() == 6,
            "{} exposures for 5 frames",
            exposed.len()
        );
        for (k, (stamp, at)) in stamps.iter().zip(&exposed).enumerate() {
            assert!(at >= stamp, "frame {k}: exposed at {at}, stamped {stamp}");
        }
        // The live sensor renders one resolution: a stream at another fails at STREAMON.
        dev.close(&c.h);
        let (_app, ours) = socketpair(
            AddressFamily::Unix,
            SockType::SeqPacket,
            None,
            SockFlag::SOCK_CLOEXEC,
        )
        .unwrap();
        let mut h = dev.open(2, Arc::new(ours));
        // SAFETY: all-zero is a valid v4l2_format.
        let mut f: sys::v4l2_format = unsafe { std::mem::zeroed() };
        f.type_ = CAPTURE;
        f.fmt.pix.width = 2560;
        f.fmt.pix.height = 720;
        f.fmt.pix.pixelformat = YUYV;
        ioctl(&dev, &mut h, vidioc::VIDIOC_S_FMT, &mut f);
        // SAFETY: all-zero is a valid v4l2_requestbuffers.
        let mut r: sys::v4l2_requestbuffers = unsafe { std::mem::zeroed() };
        r.type_ = CAPTURE;
        r.memory = MMAP;
        r.count = 1;
        ioctl(&dev, &mut h, vidioc::VIDIOC_REQBUFS, &mut r);
        let mut arg = CAPTURE.to_ne_bytes().to_vec();
        assert_eq!(
            dev.ioctl(&mut h, vidioc::VIDIOC_STREAMON as u32, &mut arg),
            Err(Errno::EIO)
        );
    }
}
