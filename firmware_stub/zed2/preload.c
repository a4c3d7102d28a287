/*
 * The emulated ZED 2's LD_PRELOAD shim: makes the nodes under $HARVESTER_ZED2_DEV (a video node
 * "videoN" and the sensor MCU's "hidrawN") behave as character devices to any program, by handing
 * their calls to the `firmware_stub zed2` server listening on $HARVESTER_ZED2_SOCKET. Every other
 * path and file descriptor goes to the real libc functions (dlsym(RTLD_NEXT)).
 *
 * Why C and not Rust: these hooks run inside foreign programs (v4l2-ctl, v4l2-compliance, our own
 * driver), at any point, possibly before the program's runtime is set up and from inside libc
 * itself; Rust's std would allocate, take locks and panic there and could recurse into the hooks.
 * This file uses only raw system calls through the real libc entry points and fixed-size buffers.
 *
 * What is answered, and how (the V4L2 UAPI, "Input/Output" and "Function Reference" chapters):
 * - open/openat (and their 64-bit and fortified names): a connection to the server, which returns
 *   the file descriptor the program gets: one end of a socket pair on which the server sends one
 *   message per filled buffer (video) or per input report (hidraw). So poll(), select() and epoll
 *   on the node are the kernel's own and mean what they mean on a V4L2 node (POLLIN while a filled
 *   buffer waits for VIDIOC_DQBUF) or on hidraw (POLLIN while a report waits for read());
 * - ioctl() and syscall(SYS_ioctl, ...) (the `v4l` crate calls the latter): the argument's bytes,
 *   _IOC_SIZE(request) of them, go to the server and come back for _IOC_READ requests; the two
 *   V4L2/UVC requests that carry a pointer to more data (VIDIOC_{G,S,TRY}_EXT_CTRLS' control array,
 *   UVCIOC_CTRL_QUERY's data, linux/uvcvideo.h) send and receive that data after the struct;
 * - mmap() of a buffer's offset (VIDIOC_QUERYBUF's m.offset): the server passes the buffer's memfd
 *   (SCM_RIGHTS) and the shim maps it, so the program and the server share the frame's pages;
 * - read() on the video node fails with EINVAL, as on a UVC node (no V4L2_CAP_READWRITE); read()
 *   on the hidraw node returns one report, as hidraw does;
 * - close(): closes the connection, which releases the file handle in the server (its buffers,
 *   its stream);
 * - stat() of a node and fstat() of its descriptor say "character device" with the node's device
 *   number (81 for video, 243 for hidraw, minor from the name), which is how v4l-utils decide
 *   what a node is (media-info.cpp: stat, then /sys/dev/char/MAJOR:MINOR/uevent);
 * - poll()'s POLLPRI and select()'s exceptfds on the video node report pending V4L2 events
 *   (VIDIOC_DQEVENT), which the server is asked for;
 * - a path under /sys/ that exists under $HARVESTER_ZED2_SYS is opened (open, fopen, opendir,
 *   stat, readlink) there instead: the emulated sysfs entries overlay the machine's.
 * A server that went away (the camera unplugged) makes every call fail with ENODEV, and the node's
 * descriptor reports POLLHUP, as a removed V4L2 device does.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <dirent.h>
#include <stdio.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/sysmacros.h>
#include <sys/syscall.h>
#include <sys/types.h>
#include <sys/un.h>
#include <unistd.h>
#include <linux/uvcvideo.h>
#include <linux/videodev2.h>

/* Message kinds of the shim <-> server protocol (firmware_stub/src/zed2/wire.rs). */
enum { MSG_OPEN = 0, MSG_IOCTL = 1, MSG_MMAP = 2, MSG_EVENTS = 3 };
enum { NODE_VIDEO = 1, NODE_HIDRAW = 2 };
#define MAX_FDS 4096
#define MAX_MSG 65536

struct node {
    int used;
    int ctl;      /* the request/answer connection */
    int kind;     /* NODE_VIDEO or NODE_HIDRAW */
    int nonblock; /* opened with O_NONBLOCK */
    dev_t rdev;   /* the device number stat() reports */
    pthread_mutex_t lock;
};

static struct node nodes[MAX_FDS];
static pthread_mutex_t table_lock = PTHREAD_MUTEX_INITIALIZER;

static int (*real_open)(const char *, int, ...);
static int (*real_open64)(const char *, int, ...);
static int (*real_openat)(int, const char *, int, ...);
static int (*real_openat64)(int, const char *, int, ...);
static int (*real_close)(int);
static int (*real_ioctl)(int, unsigned long, ...);
static long (*real_syscall)(long, ...);
static void *(*real_mmap)(void *, size_t, int, int, int, off_t);
static void *(*real_mmap64)(void *, size_t, int, int, int, off64_t);
static ssize_t (*real_read)(int, void *, size_t);
static int (*real_stat)(const char *, struct stat *);
static int (*real_lstat)(const char *, struct stat *);
static int (*real_fstat)(int, struct stat *);
static FILE *(*real_fopen)(const char *, const char *);
static DIR *(*real_opendir)(const char *);
static ssize_t (*real_readlink)(const char *, char *, size_t);
static int (*real_select)(int, fd_set *, fd_set *, fd_set *, struct timeval *);
static int (*real_poll)(struct pollfd *, nfds_t, int);

static pthread_once_t resolved = PTHREAD_ONCE_INIT;

static void resolve(void) {
    real_open = dlsym(RTLD_NEXT, "open");
    real_open64 = dlsym(RTLD_NEXT, "open64");
    real_openat = dlsym(RTLD_NEXT, "openat");
    real_openat64 = dlsym(RTLD_NEXT, "openat64");
    real_close = dlsym(RTLD_NEXT, "close");
    real_ioctl = dlsym(RTLD_NEXT, "ioctl");
    real_syscall = dlsym(RTLD_NEXT, "syscall");
    real_mmap = dlsym(RTLD_NEXT, "mmap");
    real_mmap64 = dlsym(RTLD_NEXT, "mmap64");
    real_read = dlsym(RTLD_NEXT, "read");
    real_stat = dlsym(RTLD_NEXT, "stat");
    real_lstat = dlsym(RTLD_NEXT, "lstat");
    real_fstat = dlsym(RTLD_NEXT, "fstat");
    real_fopen = dlsym(RTLD_NEXT, "fopen");
    real_opendir = dlsym(RTLD_NEXT, "opendir");
    real_readlink = dlsym(RTLD_NEXT, "readlink");
    real_select = dlsym(RTLD_NEXT, "select");
    real_poll = dlsym(RTLD_NEXT, "poll");
}

static void init(void) { pthread_once(&resolved, resolve); }

static struct node *emulated(int fd) {
    if (fd < 0 || fd >= MAX_FDS || !__atomic_load_n(&nodes[fd].used, __ATOMIC_ACQUIRE))
        return NULL;
    return &nodes[fd];
}

/* The node kind of `path` when it names an emulated node ("<dev>/videoN", "<dev>/hidrawN"), else 0. */
static int node_kind(const char *path, const char **name) {
    const char *dev = getenv("HARVESTER_ZED2_DEV");
    if (!dev || !*dev || !path)
        return 0;
    size_t n = strlen(dev);
    if (strncmp(path, dev, n) != 0 || path[n] != '/')
        return 0;
    const char *rest = path + n + 1;
    const char *digits;
    int kind;
    if (strncmp(rest, "video", 5) == 0) {
        digits = rest + 5;
        kind = NODE_VIDEO;
    } else if (strncmp(rest, "hidraw", 6) == 0) {
        digits = rest + 6;
        kind = NODE_HIDRAW;
    } else {
        return 0;
    }
    if (!*digits)
        return 0;
    for (const char *c = digits; *c; c++)
        if (*c < '0' || *c > '9')
            return 0;
    *name = rest;
    return kind;
}

/* The device number of an emulated node: V4L2's major 81, hidraw's 243 (a dynamic major on real
 * machines; any number serves, since the overlaid /sys/dev/char/ names it). */
static dev_t node_rdev(int kind, const char *name) {
    const char *digits = name + (kind == NODE_VIDEO ? 5 : 6);
    return makedev(kind == NODE_VIDEO ? 81 : 243, (unsigned)atoi(digits));
}

/* `path` under the emulated sysfs when it names /sys/X and $HARVESTER_ZED2_SYS/X exists (written
 * into `buf`), else `path` itself. */
static const char *overlay(const char *path, char *buf, size_t cap) {
    const char *sys = getenv("HARVESTER_ZED2_SYS");
    if (!sys || !*sys || !path || strncmp(path, "/sys/", 5) != 0)
        return path;
    int n = snprintf(buf, cap, "%s/%s", sys, path + 5);
    struct stat st;
    if (n <= 0 || (size_t)n >= cap || real_lstat(buf, &st) != 0)
        return path;
    return buf;
}

/* Sends one message, optionally with a descriptor; 0 or -1. */
static int send_msg(int sock, const void *buf, size_t len) {
    ssize_t r;
    do {
        r = send(sock, buf, len, MSG_NOSIGNAL);
    } while (r < 0 && errno == EINTR);
    return r == (ssize_t)len ? 0 : -1;
}

/* Receives one message and the descriptor it may carry (-1 if none); its length or -1. */
static ssize_t recv_msg(int sock, void *buf, size_t cap, int *fd) {
    union {
        struct cmsghdr h;
        char space[CMSG_SPACE(sizeof(int))];
    } control;
    struct iovec iov = {buf, cap};
    struct msghdr msg = {0};
    msg.msg_iov = &iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control.space;
    msg.msg_controllen = sizeof control.space;
    ssize_t r;
    do {
        r = recvmsg(sock, &msg, MSG_CMSG_CLOEXEC);
    } while (r < 0 && errno == EINTR);
    if (fd) {
        *fd = -1;
        struct cmsghdr *c = CMSG_FIRSTHDR(&msg);
        if (r >= 0 && c && c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_RIGHTS)
            memcpy(fd, CMSG_DATA(c), sizeof(int));
    }
    return r;
}

static int emu_open(const char *path, int flags) {
    const char *name;
    int kind = node_kind(path, &name);
    const char *sock_path = getenv("HARVESTER_ZED2_SOCKET");
    struct sockaddr_un addr = {0};
    if (!sock_path || strlen(sock_path) >= sizeof addr.sun_path) {
        errno = ENODEV;
        return -1;
    }
    addr.sun_family = AF_UNIX;
    strcpy(addr.sun_path, sock_path);
    int ctl = socket(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0);
    if (ctl < 0)
        return -1;
    if (connect(ctl, (struct sockaddr *)&addr, sizeof addr) < 0) {
        real_close(ctl);
        errno = ENODEV;
        return -1;
    }
    char msg[64];
    uint32_t head[2] = {MSG_OPEN, (uint32_t)flags};
    size_t n = strlen(name);
    if (n > sizeof msg - sizeof head)
        n = sizeof msg - sizeof head;
    memcpy(msg, head, sizeof head);
    memcpy(msg + sizeof head, name, n);
    int32_t err = ENODEV;
    int fd = -1;
    if (send_msg(ctl, msg, sizeof head + n) < 0 || recv_msg(ctl, &err, sizeof err, &fd) < (ssize_t)sizeof err) {
        real_close(ctl);
        errno = ENODEV;
        return -1;
    }
    if (err != 0 || fd < 0 || fd >= MAX_FDS) {
        if (fd >= 0)
            real_close(fd);
        real_close(ctl);
        errno = err ? err : EMFILE;
        return -1;
    }
    if (!(flags & O_CLOEXEC))
        fcntl(fd, F_SETFD, 0);
    pthread_mutex_lock(&table_lock);
    struct node *node = &nodes[fd];
    pthread_mutex_init(&node->lock, NULL);
    node->ctl = ctl;
    node->kind = kind;
    node->nonblock = (flags & O_NONBLOCK) != 0;
    node->rdev = node_rdev(kind, name);
    __atomic_store_n(&node->used, 1, __ATOMIC_RELEASE);
    pthread_mutex_unlock(&table_lock);
    return fd;
}

/* Discards the buffer-filled messages waiting on the node's descriptor (after STREAMOFF or REQBUFS,
 * which return every buffer to the application). */
static void drain_events(int fd) {
    char b;
    while (recv(fd, &b, 1, MSG_DONTWAIT) >= 0) {
    }
}

static int emu_exchange(int fd, struct node *node, unsigned long request, void *arg, size_t size,
                        size_t extra, void *extra_ptr);

static int emu_ioctl(int fd, struct node *node, unsigned long request, void *arg) {
    size_t size = _IOC_SIZE(request);
    size_t extra = 0;
    void *extra_ptr = NULL;
    unsigned int cmd = (unsigned int)request;
    if (!arg)
        size = 0; /* the server answers EFAULT for a request that needs an argument, ENOTTY for an unknown one */
    if (node->kind == NODE_VIDEO && cmd == UVCIOC_CTRL_QUERY) {
        struct uvc_xu_control_query *q = arg;
        extra = q->size;
        extra_ptr = q->data;
    } else if (node->kind == NODE_VIDEO &&
               (cmd == VIDIOC_G_EXT_CTRLS || cmd == VIDIOC_S_EXT_CTRLS || cmd == VIDIOC_TRY_EXT_CTRLS)) {
        struct v4l2_ext_controls *c = arg;
        extra = (size_t)c->count * sizeof(struct v4l2_ext_control);
        extra_ptr = c->controls;
    }
    if (8 + size + extra > MAX_MSG) {
        errno = E2BIG;
        return -1;
    }
    if (extra && !extra_ptr) {
        errno = EFAULT;
        return -1;
    }
    if (node->kind == NODE_VIDEO && cmd == VIDIOC_DQBUF && !node->nonblock) {
        /* A blocking DQBUF waits for a filled buffer; the server answers EAGAIN while it streams
         * and has none, EINVAL once the stream is off (another thread's STREAMOFF ends the wait,
         * as vb2 does), ENODEV when the device is gone. The poll's timeout bounds how late a
         * STREAMOFF is seen. */
        for (;;) {
            struct pollfd p = {fd, POLLIN, 0};
            if (real_poll(&p, 1, 100) < 0 && errno != EINTR)
                return -1;
            int r = emu_exchange(fd, node, request, arg, size, extra, extra_ptr);
            if (r == 0 || errno != EAGAIN)
                return r;
        }
    }
    return emu_exchange(fd, node, request, arg, size, extra, extra_ptr);
}

/* Sends one ioctl to the server and takes its answer. */
static int emu_exchange(int fd, struct node *node, unsigned long request, void *arg, size_t size,
                        size_t extra, void *extra_ptr) {
    static __thread unsigned char buf[MAX_MSG];
    unsigned int cmd = (unsigned int)request;
    uint32_t head[2] = {MSG_IOCTL, cmd};
    memcpy(buf, head, sizeof head);
    if (size)
        memcpy(buf + 8, arg, size);
    if (extra)
        memcpy(buf + 8 + size, extra_ptr, extra);
    pthread_mutex_lock(&node->lock);
    ssize_t got = -1;
    if (send_msg(node->ctl, buf, 8 + size + extra) == 0)
        got = recv_msg(node->ctl, buf, sizeof buf, NULL);
    pthread_mutex_unlock(&node->lock);
    if (got < 4) {
        errno = ENODEV;
        return -1;
    }
    int32_t err;
    memcpy(&err, buf, 4);
    if ((size_t)got >= 4 + size) {
        if (size && (_IOC_DIR(request) & _IOC_READ))
            memcpy(arg, buf + 4, size);
        if (extra && (size_t)got >= 4 + size + extra)
            memcpy(extra_ptr, buf + 4 + size, extra);
    }
    if (err) {
        errno = err;
        return -1;
    }
    if (node->kind == NODE_VIDEO) {
        if (cmd == VIDIOC_DQBUF) {
            char b;
            recv(fd, &b, 1, MSG_DONTWAIT);
        } else if (cmd == VIDIOC_STREAMOFF || cmd == VIDIOC_REQBUFS) {
            drain_events(fd);
        }
    }
    return 0;
}

static void *emu_mmap(struct node *node, void *addr, size_t len, int prot, int flags, off_t offset) {
    unsigned char msg[24];
    uint32_t head[2] = {MSG_MMAP, 0};
    uint64_t off = (uint64_t)offset, length = len;
    memcpy(msg, head, 8);
    memcpy(msg + 8, &off, 8);
    memcpy(msg + 16, &length, 8);
    int32_t err = ENODEV;
    int memfd = -1;
    pthread_mutex_lock(&node->lock);
    ssize_t got = -1;
    if (send_msg(node->ctl, msg, sizeof msg) == 0)
        got = recv_msg(node->ctl, &err, sizeof err, &memfd);
    pthread_mutex_unlock(&node->lock);
    if (got < (ssize_t)sizeof err)
        err = ENODEV;
    if (err || memfd < 0) {
        if (memfd >= 0)
            real_close(memfd);
        errno = err ? err : EINVAL;
        return MAP_FAILED;
    }
    void *p = real_mmap(addr, len, prot, flags, memfd, 0);
    int saved = errno;
    real_close(memfd);
    errno = saved;
    return p;
}

static int open_common(const char *path, int flags, int (*next)(const char *, int, ...), mode_t mode) {
    init();
    const char *name;
    char buf[4096];
    if (node_kind(path, &name))
        return emu_open(path, flags);
    return next(overlay(path, buf, sizeof buf), flags, mode);
}

static mode_t mode_arg(int flags, va_list ap) {
    return (flags & (O_CREAT | O_TMPFILE)) ? va_arg(ap, mode_t) : 0;
}

int open(const char *path, int flags, ...) {
    va_list ap;
    va_start(ap, flags);
    mode_t mode = mode_arg(flags, ap);
    va_end(ap);
    init();
    return open_common(path, flags, real_open, mode);
}

int open64(const char *path, int flags, ...) {
    va_list ap;
    va_start(ap, flags);
    mode_t mode = mode_arg(flags, ap);
    va_end(ap);
    init();
    return open_common(path, flags, real_open64, mode);
}

int __open_2(const char *path, int flags) {
    init();
    return open_common(path, flags, real_open, 0);
}

int __open64_2(const char *path, int flags) {
    init();
    return open_common(path, flags, real_open64, 0);
}

static int openat_common(int dirfd, const char *path, int flags, mode_t mode,
                         int (*next)(int, const char *, int, ...)) {
    init();
    const char *name;
    char buf[4096];
    if (path && (path[0] == '/' || dirfd == AT_FDCWD) && node_kind(path, &name))
        return emu_open(path, flags);
    return next(dirfd, overlay(path, buf, sizeof buf), flags, mode);
}

int openat(int dirfd, const char *path, int flags, ...) {
    va_list ap;
    va_start(ap, flags);
    mode_t mode = mode_arg(flags, ap);
    va_end(ap);
    init();
    return openat_common(dirfd, path, flags, mode, real_openat);
}

int openat64(int dirfd, const char *path, int flags, ...) {
    va_list ap;
    va_start(ap, flags);
    mode_t mode = mode_arg(flags, ap);
    va_end(ap);
    init();
    return openat_common(dirfd, path, flags, mode, real_openat64);
}

int close(int fd) {
    init();
    struct node *node = emulated(fd);
    if (node) {
        pthread_mutex_lock(&table_lock);
        __atomic_store_n(&node->used, 0, __ATOMIC_RELEASE);
        real_close(node->ctl);
        pthread_mutex_unlock(&table_lock);
    }
    return real_close(fd);
}

int ioctl(int fd, unsigned long request, ...) {
    va_list ap;
    va_start(ap, request);
    void *arg = va_arg(ap, void *);
    va_end(ap);
    init();
    struct node *node = emulated(fd);
    if (node)
        return emu_ioctl(fd, node, request, arg);
    return real_ioctl(fd, request, arg);
}

long syscall(long number, ...) {
    va_list ap;
    va_start(ap, number);
    long a[6];
    for (int i = 0; i < 6; i++)
        a[i] = va_arg(ap, long);
    va_end(ap);
    init();
    if (number == SYS_ioctl) {
        struct node *node = emulated((int)a[0]);
        if (node)
            return emu_ioctl((int)a[0], node, (unsigned long)a[1], (void *)a[2]);
    }
    return real_syscall(number, a[0], a[1], a[2], a[3], a[4], a[5]);
}

void *mmap(void *addr, size_t len, int prot, int flags, int fd, off_t offset) {
    init();
    struct node *node = emulated(fd);
    if (node && node->kind == NODE_VIDEO)
        return emu_mmap(node, addr, len, prot, flags, offset);
    return real_mmap(addr, len, prot, flags, fd, offset);
}

void *mmap64(void *addr, size_t len, int prot, int flags, int fd, off64_t offset) {
    init();
    struct node *node = emulated(fd);
    if (node && node->kind == NODE_VIDEO)
        return emu_mmap(node, addr, len, prot, flags, (off_t)offset);
    return real_mmap64(addr, len, prot, flags, fd, offset);
}

ssize_t read(int fd, void *buf, size_t count) {
    init();
    struct node *node = emulated(fd);
    if (node && node->kind == NODE_VIDEO) {
        errno = EINVAL;
        return -1;
    }
    return real_read(fd, buf, count);
}

/* A character device with the node's number, on top of what the placeholder file or the socket
 * says (owner, times). */
static void as_char_device(struct stat *st, dev_t rdev) {
    st->st_mode = S_IFCHR | 0660;
    st->st_rdev = rdev;
    st->st_size = 0;
}

static int stat_common(const char *path, struct stat *st, int (*next)(const char *, struct stat *)) {
    init();
    const char *name;
    char buf[4096];
    int kind = node_kind(path, &name);
    int r = next(kind ? path : overlay(path, buf, sizeof buf), st);
    if (r == 0 && kind)
        as_char_device(st, node_rdev(kind, name));
    return r;
}

int stat(const char *path, struct stat *st) {
    init();
    return stat_common(path, st, real_stat);
}
int stat64(const char *path, struct stat64 *st) {
    init();
    return stat_common(path, (struct stat *)st, real_stat);
}
int lstat(const char *path, struct stat *st) {
    init();
    return stat_common(path, st, real_lstat);
}
int lstat64(const char *path, struct stat64 *st) {
    init();
    return stat_common(path, (struct stat *)st, real_lstat);
}

int fstat(int fd, struct stat *st) {
    init();
    int r = real_fstat(fd, st);
    struct node *node = emulated(fd);
    if (r == 0 && node)
        as_char_device(st, node->rdev);
    return r;
}

int fstat64(int fd, struct stat64 *st) { return fstat(fd, (struct stat *)st); }

FILE *fopen(const char *path, const char *mode) {
    init();
    char buf[4096];
    return real_fopen(overlay(path, buf, sizeof buf), mode);
}

FILE *fopen64(const char *path, const char *mode) { return fopen(path, mode); }

DIR *opendir(const char *path) {
    init();
    char buf[4096];
    return real_opendir(overlay(path, buf, sizeof buf));
}

ssize_t readlink(const char *path, char *out, size_t cap) {
    init();
    char buf[4096];
    return real_readlink(overlay(path, buf, sizeof buf), out, cap);
}

/* The number of V4L2 events waiting for the node's file handle. */
static unsigned events_pending(struct node *node) {
    uint32_t head[2] = {MSG_EVENTS, 0};
    unsigned char answer[8];
    pthread_mutex_lock(&node->lock);
    ssize_t got = -1;
    if (send_msg(node->ctl, head, sizeof head) == 0)
        got = recv_msg(node->ctl, answer, sizeof answer, NULL);
    pthread_mutex_unlock(&node->lock);
    if (got < 8)
        return 0;
    uint32_t n;
    memcpy(&n, answer + 4, 4);
    return n;
}

int select(int nfds, fd_set *r, fd_set *w, fd_set *e, struct timeval *tv) {
    init();
    fd_set ready;
    FD_ZERO(&ready);
    int found = 0;
    for (int fd = 0; e && fd < nfds && fd < MAX_FDS; fd++) {
        struct node *node = emulated(fd);
        if (!node || node->kind != NODE_VIDEO || !FD_ISSET(fd, e))
            continue;
        FD_CLR(fd, e);
        if (events_pending(node)) {
            FD_SET(fd, &ready);
            found++;
        }
    }
    if (!found)
        return real_select(nfds, r, w, e, tv);
    struct timeval zero = {0, 0};
    int n = real_select(nfds, r, w, e, &zero);
    if (n < 0)
        return n;
    for (int fd = 0; fd < nfds && fd < MAX_FDS; fd++)
        if (FD_ISSET(fd, &ready))
            FD_SET(fd, e);
    return n + found;
}

int poll(struct pollfd *fds, nfds_t n, int timeout) {
    init();
    int found = 0;
    for (nfds_t i = 0; i < n; i++) {
        struct node *node = emulated(fds[i].fd);
        if (node && node->kind == NODE_VIDEO && (fds[i].events & POLLPRI) && events_pending(node))
            found++;
    }
    int r = real_poll(fds, n, found ? 0 : timeout);
    if (r < 0 || !found)
        return r;
    for (nfds_t i = 0; i < n; i++) {
        struct node *node = emulated(fds[i].fd);
        if (node && node->kind == NODE_VIDEO && (fds[i].events & POLLPRI) && events_pending(node)) {
            if (!fds[i].revents)
                r++;
            fds[i].revents |= POLLPRI;
        }
    }
    return r;
}
