// libcamera shim: the C boundary of drivers/libcamera_shim.h over the
// libcamera C++ API. Written against Debian 12's libcamera 0.0.3; API
// changes of later releases are behind LIBCAMERA_VERSION guards:
//   0.1: generateConfiguration() takes a Span of roles (no StreamRoles)
//   0.2: CameraConfiguration::transform replaced by orientation
// One raw stream (StreamRole::Raw), one request per allocated buffer,
// each buffer's plane 0 mapped once. Completed requests are handed from
// libcamera's thread to the caller through a mutex/condition-variable
// queue. Compile-tested only: no camera exists on the build machines.
#include "drivers/libcamera_shim.h"

#include <algorithm>
#include <array>
#include <cctype>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <sys/mman.h>

#include <libcamera/libcamera.h>
#if __has_include(<libcamera/version.h>)
#include <libcamera/version.h>
#endif
#ifndef LIBCAMERA_VERSION_MAJOR
#define LIBCAMERA_VERSION_MAJOR 0
#define LIBCAMERA_VERSION_MINOR 0
#endif
#define FACET_LC_AT_LEAST(maj, min)                                                     \
	(LIBCAMERA_VERSION_MAJOR > (maj) ||                                              \
	 (LIBCAMERA_VERSION_MAJOR == (maj) && LIBCAMERA_VERSION_MINOR >= (min)))

using namespace libcamera;

namespace {

// libcamera allows one CameraManager per process: shared by all cameras.
std::mutex g_cm_mutex;
CameraManager *g_cm;
int g_cm_users;

void say(char *msg, size_t n, const std::string &text)
{
	std::snprintf(msg, n, "%s", text.c_str());
}

struct Mapping {
	void *base = MAP_FAILED;
	size_t length = 0;
	const uint8_t *data = nullptr;
};

struct Shim {
	std::string id;
	std::shared_ptr<Camera> cam;
	std::unique_ptr<CameraConfiguration> config;
	std::unique_ptr<FrameBufferAllocator> alloc;
	Stream *stream = nullptr;
	std::vector<std::unique_ptr<Request>> requests;
	std::vector<Mapping> maps;
	bool acquired = false, started = false;

	std::mutex mu;
	std::condition_variable cv;
	std::deque<Request *> done;
	bool gone = false;
	std::string desc;

	void onComplete(Request *r)
	{
		std::lock_guard<std::mutex> lock(mu);
		done.push_back(r);
		cv.notify_one();
	}
	void onDisconnect()
	{
		std::lock_guard<std::mutex> lock(mu);
		gone = true;
		cv.notify_all();
	}
};

std::unique_ptr<CameraConfiguration> raw_configuration(Camera &cam)
{
#if FACET_LC_AT_LEAST(0, 1)
	std::array<StreamRole, 1> roles{ StreamRole::Raw };
	return cam.generateConfiguration(roles);
#else
	return cam.generateConfiguration(StreamRoles{ StreamRole::Raw });
#endif
}

void identity_orientation(CameraConfiguration &c)
{
#if FACET_LC_AT_LEAST(0, 2)
	c.orientation = Orientation::Rotate0;
#else
	c.transform = Transform::Identity;
#endif
}

// "R12" -> mono 12; "SRGGB10_CSI2P" -> bayer 10 packed; else depth 0.
struct Kind {
	bool mono = false, bayer = false, packed = false;
	int depth = 0;
};

Kind kind_of(const PixelFormat &pf)
{
	Kind k;
	std::string s = pf.toString();
	size_t p = 0;
	if (s.size() >= 2 && s[0] == 'R' && std::isdigit((unsigned char)s[1])) {
		k.mono = true;
		p = 1;
	} else if (s.size() >= 6 && s[0] == 'S' &&
		   (s.compare(1, 4, "RGGB") == 0 || s.compare(1, 4, "GRBG") == 0 ||
		    s.compare(1, 4, "GBRG") == 0 || s.compare(1, 4, "BGGR") == 0)) {
		k.bayer = true;
		p = 5;
	} else {
		return k;
	}
	size_t q = p;
	while (q < s.size() && std::isdigit((unsigned char)s[q]))
		q++;
	int d = 0;
	for (size_t i = p; i < q && d < 100; i++)
		d = d * 10 + (s[i] - '0');
	std::string rest = s.substr(q);
	k.packed = rest == "_CSI2P";
	if ((d == 8 || d == 10 || d == 12 || d == 16) && (rest.empty() || (k.packed && (d == 10 || d == 12))))
		k.depth = d;
	return k;
}

// The exact depth, else the smallest deeper, else the deepest; unpacked
// before packed at equal depth.
bool better(const Kind &a, const Kind &b, int want)
{
	if (b.depth == 0)
		return true;
	if (a.depth != b.depth) {
		bool a_ok = a.depth >= want, b_ok = b.depth >= want;
		if (a_ok != b_ok)
			return a_ok;
		return a_ok ? a.depth < b.depth : a.depth > b.depth;
	}
	return !a.packed && b.packed;
}

void unmap_all(Shim *s)
{
	for (Mapping &m : s->maps)
		if (m.base != MAP_FAILED)
			munmap(m.base, m.length);
	s->maps.clear();
}

void free_buffers(Shim *s)
{
	s->requests.clear();
	unmap_all(s);
	if (s->alloc && s->stream)
		s->alloc->free(s->stream);
	s->alloc.reset();
	s->stream = nullptr;
}

int map_buffer(Shim *s, const FrameBuffer &fb, char *msg, size_t n)
{
	Mapping m;
	const FrameBuffer::Plane &pl = fb.planes()[0];
	size_t offset = pl.offset == FrameBuffer::Plane::kInvalidOffset ? 0 : pl.offset;
	m.length = offset + pl.length;
	m.base = mmap(nullptr, m.length, PROT_READ, MAP_SHARED, pl.fd.get(), 0);
	if (m.base == MAP_FAILED) {
		int e = errno;
		say(msg, n, std::string("mmap of a frame buffer: ") + std::strerror(e));
		return -e;
	}
	m.data = static_cast<const uint8_t *>(m.base) + offset;
	s->maps.push_back(m);
	return 0;
}

void set_controls(const Shim *s, Request *r, double exposure_us, double gain)
{
	ControlList &c = r->controls();
	const ControlInfoMap &info = s->cam->controls();
	if (info.find(&controls::AeEnable) != info.end())
		c.set(controls::AeEnable, false);
	if (info.find(&controls::ExposureTime) != info.end())
		c.set(controls::ExposureTime, static_cast<int32_t>(std::lround(exposure_us)));
	if (info.find(&controls::AnalogueGain) != info.end())
		c.set(controls::AnalogueGain, static_cast<float>(gain));
}

// ---- the C boundary --------------------------------------------------------

int shim_open(const char *camera_id, void **out, char *msg, size_t n)
{
	std::lock_guard<std::mutex> lock(g_cm_mutex);
	if (!g_cm) {
		// library code does not log: libcamera's chatter (INFO/WARN on
		// stderr) is kept to errors unless the user asked for more
		// (read once, when libcamera's logger starts; 0 = keep the user's)
		setenv("LIBCAMERA_LOG_LEVELS", "*:ERROR", 0);
		g_cm = new CameraManager();
		int r = g_cm->start();
		if (r < 0) {
			delete g_cm;
			g_cm = nullptr;
			say(msg, n, std::string("camera manager did not start: ") + std::strerror(-r));
			return r;
		}
	}
	g_cm_users++;
	auto s = std::make_unique<Shim>();
	s->id = camera_id;
	s->cam = g_cm->get(camera_id);
	if (!s->cam) {
		std::string known;
		for (const auto &c : g_cm->cameras())
			known += (known.empty() ? "" : ", ") + c->id();
		say(msg, n, "no such camera (cameras: " + (known.empty() ? "none" : known) + ")");
		if (--g_cm_users == 0) {
			g_cm->stop();
			delete g_cm;
			g_cm = nullptr;
		}
		return -ENODEV;
	}
	if (s->cam->acquire() < 0) {
		say(msg, n, "camera in use by another process");
		s->cam.reset();
		if (--g_cm_users == 0) {
			g_cm->stop();
			delete g_cm;
			g_cm = nullptr;
		}
		return -EBUSY;
	}
	s->acquired = true;
	s->cam->requestCompleted.connect(s.get(), &Shim::onComplete);
	s->cam->disconnected.connect(s.get(), &Shim::onDisconnect);
	s->desc = "camera " + s->id + " (libcamera " + CameraManager::version() + ")";
	*out = s.release();
	return 0;
}

int shim_limits(void *p, struct facet_lc_limits *out)
{
	Shim *s = static_cast<Shim *>(p);
	*out = facet_lc_limits{};
	const ControlInfoMap &info = s->cam->controls();
	auto e = info.find(&controls::ExposureTime);
	if (e != info.end()) {
		out->has_exposure = true;
		out->min_exposure_us = e->second.min().get<int32_t>();
		out->max_exposure_us = e->second.max().get<int32_t>();
	}
	auto g = info.find(&controls::AnalogueGain);
	if (g != info.end()) {
		out->has_gain = true;
		out->min_gain = g->second.min().get<float>();
		out->max_gain = g->second.max().get<float>();
	}
	std::unique_ptr<CameraConfiguration> c = raw_configuration(*s->cam);
	if (!c || c->size() == 0)
		return 0;   // no raw stream: configure() says so
	const StreamFormats &f = c->at(0).formats();
	bool first = true;
	for (const PixelFormat &pf : f.pixelformats()) {
		Kind k = kind_of(pf);
		if (k.depth == 0)
			continue;
		out->offers_mono |= k.mono;
		out->offers_bayer |= k.bayer;
		SizeRange r = f.range(pf);
		if (first || (int)r.min.width < out->min_width)
			out->min_width = (int)r.min.width;
		if (first || (int)r.min.height < out->min_height)
			out->min_height = (int)r.min.height;
		out->max_width = std::max(out->max_width, (int)r.max.width);
		out->max_height = std::max(out->max_height, (int)r.max.height);
		first = false;
	}
	return 0;
}

int shim_configure(void *p, struct facet_lc_format *fmt, char *msg, size_t n)
{
	Shim *s = static_cast<Shim *>(p);
	free_buffers(s);
	s->config = raw_configuration(*s->cam);
	if (!s->config || s->config->size() == 0) {
		say(msg, n, "camera offers no raw stream");
		return -ENOTSUP;
	}
	StreamConfiguration &sc = s->config->at(0);
	PixelFormat chosen;
	Kind best;
	for (const PixelFormat &pf : sc.formats().pixelformats()) {
		Kind k = kind_of(pf);
		if (k.depth == 0 || (fmt->mono ? !k.mono : !k.bayer))
			continue;
		if (better(k, best, fmt->bit_depth)) {
			best = k;
			chosen = pf;
		}
	}
	if (!chosen.isValid()) {
		say(msg, n, std::string("camera offers no ") + (fmt->mono ? "mono (R8..R16)" : "Bayer") +
				    " raw format");
		return -ENOTSUP;
	}
	sc.pixelFormat = chosen;
	sc.size = Size(static_cast<unsigned>(fmt->width), static_cast<unsigned>(fmt->height));
	sc.bufferCount = std::max(sc.bufferCount, 4u);
	identity_orientation(*s->config);
	if (s->config->validate() == CameraConfiguration::Invalid) {
		say(msg, n, "configuration " + sc.toString() + " rejected");
		return -EINVAL;
	}
	int r = s->cam->configure(s->config.get());
	if (r < 0) {
		say(msg, n, "configure " + sc.toString() + ": " + std::strerror(-r));
		return r;
	}
	s->stream = sc.stream();
	s->alloc = std::make_unique<FrameBufferAllocator>(s->cam);
	if ((r = s->alloc->allocate(s->stream)) <= 0) {
		say(msg, n, "cannot allocate frame buffers");
		free_buffers(s);
		return r < 0 ? r : -ENOMEM;
	}
	const auto &buffers = s->alloc->buffers(s->stream);
	for (size_t i = 0; i < buffers.size(); i++) {
		std::unique_ptr<Request> req = s->cam->createRequest(i);
		if (!req || req->addBuffer(s->stream, buffers[i].get()) < 0) {
			say(msg, n, "cannot create a capture request");
			free_buffers(s);
			return -ENOMEM;
		}
		if ((r = map_buffer(s, *buffers[i], msg, n)) < 0) {
			free_buffers(s);
			return r;
		}
		s->requests.push_back(std::move(req));
	}
	std::snprintf(fmt->name, sizeof(fmt->name), "%s", sc.pixelFormat.toString().c_str());
	fmt->width = static_cast<int>(sc.size.width);
	fmt->height = static_cast<int>(sc.size.height);
	fmt->stride = sc.stride;
	fmt->frame_bytes = sc.frameSize;
	return 0;
}

int shim_start(void *p, double exposure_us, double gain, char *msg, size_t n)
{
	Shim *s = static_cast<Shim *>(p);
	if (s->requests.empty()) {
		say(msg, n, "start before configure");
		return -EINVAL;
	}
	{
		std::lock_guard<std::mutex> lock(s->mu);
		s->done.clear();
	}
	int r = s->cam->start();
	if (r < 0) {
		say(msg, n, std::string("start: ") + std::strerror(-r));
		return r;
	}
	s->started = true;
	for (auto &req : s->requests) {
		set_controls(s, req.get(), exposure_us, gain);
		if ((r = s->cam->queueRequest(req.get())) < 0) {
			say(msg, n, std::string("queueRequest: ") + std::strerror(-r));
			return r;
		}
	}
	return 0;
}

int shim_wait(void *p, int timeout_ms, struct facet_lc_frame *f, char *msg, size_t n)
{
	Shim *s = static_cast<Shim *>(p);
	Request *req;
	{
		std::unique_lock<std::mutex> lock(s->mu);
		s->cv.wait_for(lock, std::chrono::milliseconds(timeout_ms),
			       [s] { return !s->done.empty() || s->gone; });
		if (s->done.empty()) {
			if (s->gone) {
				say(msg, n, "camera disconnected");
				return -ENODEV;
			}
			return -ETIMEDOUT;
		}
		req = s->done.front();
		s->done.pop_front();
	}
	*f = facet_lc_frame{};
	f->request = static_cast<unsigned>(req->cookie());
	FrameBuffer *fb = req->findBuffer(s->stream);
	const FrameMetadata &md = fb->metadata();
	f->ok = req->status() == Request::RequestComplete && md.status == FrameMetadata::FrameSuccess;
	f->sequence = md.sequence;
	f->bytes = md.planes().size() ? md.planes()[0].bytesused : 0;
	f->data = f->request < s->maps.size() ? s->maps[f->request].data : nullptr;
	const ControlList &meta = req->metadata();
	auto ts = meta.get(controls::SensorTimestamp);
	f->sensor_ts_ns = ts ? *ts : static_cast<int64_t>(md.timestamp);
	auto exp = meta.get(controls::ExposureTime);
	f->exposure_us = exp ? static_cast<double>(*exp) : -1.0;
	auto gain = meta.get(controls::AnalogueGain);
	f->gain = gain ? static_cast<double>(*gain) : -1.0;
	return 0;
}

int shim_requeue(void *p, unsigned index, double exposure_us, double gain, char *msg, size_t n)
{
	Shim *s = static_cast<Shim *>(p);
	if (index >= s->requests.size()) {
		say(msg, n, "unknown request");
		return -EINVAL;
	}
	Request *req = s->requests[index].get();
	req->reuse(Request::ReuseBuffers);
	set_controls(s, req, exposure_us, gain);
	int r = s->cam->queueRequest(req);
	if (r < 0) {
		std::lock_guard<std::mutex> lock(s->mu);
		if (s->gone)
			return -ENODEV;
		say(msg, n, std::string("queueRequest: ") + std::strerror(-r));
	}
	return r;
}

int shim_stop(void *p)
{
	Shim *s = static_cast<Shim *>(p);
	int r = 0;
	if (s->started)
		r = s->cam->stop();   // completes every pending request as cancelled
	s->started = false;
	std::lock_guard<std::mutex> lock(s->mu);
	s->done.clear();
	return r;
}

void shim_close(void *p)
{
	Shim *s = static_cast<Shim *>(p);
	if (!s)
		return;
	shim_stop(s);
	s->cam->requestCompleted.disconnect(s);
	s->cam->disconnected.disconnect(s);
	free_buffers(s);
	s->config.reset();
	if (s->acquired)
		s->cam->release();
	s->cam.reset();
	delete s;
	std::lock_guard<std::mutex> lock(g_cm_mutex);
	if (--g_cm_users == 0) {
		g_cm->stop();
		delete g_cm;
		g_cm = nullptr;
	}
}

const char *shim_describe(void *p)
{
	return static_cast<Shim *>(p)->desc.c_str();
}

} // namespace

/* Built as the module facet-libcamera (common/module.h): the libcamera
 * driver looks these two up by name when it opens a camera. */
extern "C" {
FACET_MODULE_DEFINE_ABI;
}

extern "C" const struct facet_lc_shim_ops facet_lc_shim_libcamera = {
	shim_open,    shim_limits, shim_configure, shim_start,    shim_wait,
	shim_requeue, shim_stop,   shim_close,     shim_describe,
};
