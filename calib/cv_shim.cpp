/* OpenCV behind a C header (see cv_shim.h). Kept minimal: data is copied
 * into cv::Mat, the call is made, results are copied back. */
#include "calib/cv_shim.h"

#include <cerrno>
#include <cmath>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/calib3d.hpp>

namespace {

cv::Mat camera_matrix(const facet_cv_intrinsics *cam)
{
	cv::Mat K = cv::Mat::eye(3, 3, CV_64F);
	K.at<double>(0, 0) = cam->fx;
	K.at<double>(1, 1) = cam->fy;
	K.at<double>(0, 2) = cam->cx;
	K.at<double>(1, 2) = cam->cy;
	return K;
}

std::vector<cv::Point3f> object_points(int n, const double *obj)
{
	std::vector<cv::Point3f> v;
	for (int i = 0; i < n; i++)
		v.emplace_back((float)obj[3 * i], (float)obj[3 * i + 1], (float)obj[3 * i + 2]);
	return v;
}

std::vector<cv::Point2f> image_points(int n, const double *img)
{
	std::vector<cv::Point2f> v;
	for (int i = 0; i < n; i++)
		v.emplace_back((float)img[2 * i], (float)img[2 * i + 1]);
	return v;
}

double reproj_rms(const std::vector<cv::Point3f> &obj, const std::vector<cv::Point2f> &img,
		  const cv::Mat &rvec, const cv::Mat &tvec, const cv::Mat &K, const cv::Mat &D)
{
	std::vector<cv::Point2f> proj;
	cv::projectPoints(obj, rvec, tvec, K, D, proj);
	double s = 0;
	for (size_t i = 0; i < img.size(); i++) {
		double du = proj[i].x - img[i].x, dv = proj[i].y - img[i].y;
		s += du * du + dv * dv;
	}
	return img.empty() ? 0 : std::sqrt(s / (double)img.size());
}

} // namespace

static int facet_cv_find_chessboard(const uint8_t *gray, int w, int h, int cols, int rows,
					double *corners)
{
	if (!gray || !corners || w <= 0 || h <= 0 || cols < 2 || rows < 2)
		return -EINVAL;
	try {
		cv::Mat im(h, w, CV_8UC1, const_cast<uint8_t *>(gray));
		std::vector<cv::Point2f> pts;
		bool found = cv::findChessboardCorners(im, cv::Size(cols, rows), pts,
				cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_NORMALIZE_IMAGE);
		if (!found || (int)pts.size() != cols * rows)
			return -ENOENT;
		/* Window about a third of the smallest corner spacing, within 3..11 px. */
		double spacing = 1e9;
		for (int r = 0; r < rows; r++)
			for (int c = 0; c + 1 < cols; c++) {
				cv::Point2f d = pts[r * cols + c + 1] - pts[r * cols + c];
				spacing = std::min(spacing, (double)std::hypot(d.x, d.y));
			}
		int win = (int)std::lround(spacing / 3.0);
		win = std::max(3, std::min(11, win));
		cv::cornerSubPix(im, pts, cv::Size(win, win), cv::Size(-1, -1),
				 cv::TermCriteria(cv::TermCriteria::EPS | cv::TermCriteria::COUNT, 100, 1e-4));
		for (size_t i = 0; i < pts.size(); i++) {
			corners[2 * i] = pts[i].x;
			corners[2 * i + 1] = pts[i].y;
		}
		return 0;
	} catch (const cv::Exception &) {
		return -EINVAL;
	}
}

static int facet_cv_calibrate(int n_views, int n_pts, const double *obj, const double *img,
				  int w, int h, int fix_k3, facet_cv_intrinsics *cam,
				  double *rvecs, double *tvecs, double *per_view_rms, double *rms)
{
	if (n_views < 1 || n_pts < 4 || !obj || !img || !cam || !rms)
		return -EINVAL;
	try {
		std::vector<std::vector<cv::Point3f>> objs;
		std::vector<std::vector<cv::Point2f>> imgs;
		for (int i = 0; i < n_views; i++) {
			objs.push_back(object_points(n_pts, obj));
			imgs.push_back(image_points(n_pts, img + (size_t)2 * n_pts * i));
		}
		cv::Mat K, D;
		std::vector<cv::Mat> rv, tv;
		*rms = cv::calibrateCamera(objs, imgs, cv::Size(w, h), K, D, rv, tv,
			fix_k3 ? cv::CALIB_FIX_K3 : 0,
			cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 100, 1e-12));
		cam->fx = K.at<double>(0, 0);
		cam->fy = K.at<double>(1, 1);
		cam->cx = K.at<double>(0, 2);
		cam->cy = K.at<double>(1, 2);
		for (int k = 0; k < 5; k++)
			cam->dist[k] = k < (int)D.total() ? D.at<double>(k) : 0.0;
		for (int i = 0; i < n_views; i++) {
			for (int k = 0; k < 3; k++) {
				if (rvecs)
					rvecs[3 * i + k] = rv[i].at<double>(k);
				if (tvecs)
					tvecs[3 * i + k] = tv[i].at<double>(k);
			}
			if (per_view_rms)
				per_view_rms[i] = reproj_rms(objs[i], imgs[i], rv[i], tv[i], K, D);
		}
		return std::isfinite(*rms) ? 0 : -EINVAL;
	} catch (const cv::Exception &) {
		return -EINVAL;
	}
}

static int facet_cv_solve_pnp(int n, const double *obj, const double *img,
				  const facet_cv_intrinsics *cam, double rvec[3], double tvec[3],
				  double *rms)
{
	if (n < 4 || !obj || !img || !cam)
		return -EINVAL;
	try {
		std::vector<cv::Point3f> o = object_points(n, obj);
		std::vector<cv::Point2f> p = image_points(n, img);
		cv::Mat K = camera_matrix(cam);
		cv::Mat D(1, 5, CV_64F);
		for (int k = 0; k < 5; k++)
			D.at<double>(k) = cam->dist[k];
		/* A planar target seen nearly face-on has two poses that fit almost
		 * equally well (IPPE returns both); refine each, keep the better. */
		std::vector<cv::Mat> rvs, tvs;
		cv::solvePnPGeneric(o, p, K, D, rvs, tvs, false, cv::SOLVEPNP_IPPE);
		if (rvs.empty())
			return -EINVAL;
		cv::Mat rv, tv;
		double best = HUGE_VAL;
		for (size_t i = 0; i < rvs.size(); i++) {
			cv::solvePnPRefineLM(o, p, K, D, rvs[i], tvs[i],
				cv::TermCriteria(cv::TermCriteria::EPS | cv::TermCriteria::COUNT, 100, 1e-12));
			double e = reproj_rms(o, p, rvs[i], tvs[i], K, D);
			if (e < best) {
				best = e;
				rv = rvs[i];
				tv = tvs[i];
			}
		}
		for (int k = 0; k < 3; k++) {
			rvec[k] = rv.at<double>(k);
			tvec[k] = tv.at<double>(k);
		}
		if (rms)
			*rms = reproj_rms(o, p, rv, tv, K, D);
		return 0;
	} catch (const cv::Exception &) {
		return -EINVAL;
	}
}

/* Built as the module facet-opencv (common/module.h): calib/cv_load.c
 * looks these two up by name on first use. */
extern "C" {
FACET_MODULE_DEFINE_ABI;
}

extern "C" const struct facet_cv_ops facet_cv_opencv = {
	facet_cv_find_chessboard,
	facet_cv_calibrate,
	facet_cv_solve_pnp,
};
