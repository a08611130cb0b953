#!/usr/bin/env python3
"""Reference pipeline for the sarmap-agent benchmark: the same model through Python
onnxruntime + numpy (+ OpenCV for decode/resize), with Ultralytics-style pre/post-processing
(LetterBox(auto=False) with cv2.INTER_LINEAR and gray 114, BGR->RGB, /255, NCHW; conf filter,
class-aware NMS via cv2.dnn.NMSBoxes, scale_boxes/scale_coords back to the original image).

Usage: python_pipeline.py MODEL.onnx IMAGE [IMAGE ...] [--frames N] [--threads T]
Prints per-stage mean milliseconds and frames/s as one JSON line.
"""
import json
import sys
import time

import cv2
import numpy as np
import onnxruntime as ort


def letterbox(img, new=(640, 640)):
    h, w = img.shape[:2]
    r = min(new[0] / h, new[1] / w)
    nw, nh = int(round(w * r)), int(round(h * r))
    dw, dh = (new[1] - nw) / 2, (new[0] - nh) / 2
    if (w, h) != (nw, nh):
        img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR)
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    img = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(114, 114, 114))
    return img, r, (left, top)


def preprocess(img):
    lb, r, pad = letterbox(img)
    x = lb[..., ::-1].transpose(2, 0, 1)[None]  # BGR->RGB, HWC->NCHW
    x = np.ascontiguousarray(x, dtype=np.float32) / 255.0
    return x, r, pad


def postprocess(out, r, pad, shape, conf=0.5, iou=0.7, nk=17, max_det=300):
    p = out[0].T  # [N, 56]
    scores = p[:, 4]
    m = scores > conf
    p, scores = p[m], scores[m]
    boxes = p[:, :4].copy()
    xywh = np.stack([boxes[:, 0] - boxes[:, 2] / 2, boxes[:, 1] - boxes[:, 3] / 2, boxes[:, 2], boxes[:, 3]], 1)
    keep = cv2.dnn.NMSBoxes(xywh.tolist(), scores.tolist(), conf, iou) if len(p) else []
    keep = np.asarray(keep, dtype=int).reshape(-1)[:max_det]
    p, scores = p[keep], scores[keep]
    xyxy = np.stack([p[:, 0] - p[:, 2] / 2, p[:, 1] - p[:, 3] / 2, p[:, 0] + p[:, 2] / 2, p[:, 1] + p[:, 3] / 2], 1)
    xyxy[:, [0, 2]] = ((xyxy[:, [0, 2]] - pad[0]) / r).clip(0, shape[1])
    xyxy[:, [1, 3]] = ((xyxy[:, [1, 3]] - pad[1]) / r).clip(0, shape[0])
    kpts = p[:, 5:5 + nk * 3].reshape(-1, nk, 3).copy()
    kpts[..., 0] = ((kpts[..., 0] - pad[0]) / r).clip(0, shape[1])
    kpts[..., 1] = ((kpts[..., 1] - pad[1]) / r).clip(0, shape[0])
    return xyxy, scores, kpts


def main(argv):
    frames, threads, paths = 30, 0, []
    i = 0
    while i < len(argv):
        if argv[i] == "--frames":
            frames = int(argv[i + 1]); i += 2
        elif argv[i] == "--threads":
            threads = int(argv[i + 1]); i += 2
        else:
            paths.append(argv[i]); i += 1
    model, images = paths[0], paths[1:]
    so = ort.SessionOptions()
    if threads:
        so.intra_op_num_threads = threads
    sess = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    raw = [open(p, "rb").read() for p in images]
    # Warm-up.
    sess.run(None, {name: preprocess(cv2.imdecode(np.frombuffer(raw[0], np.uint8), cv2.IMREAD_COLOR))[0]})
    t = {"decode": 0.0, "preprocess": 0.0, "inference": 0.0, "postprocess": 0.0}
    dets = 0
    t_start = time.perf_counter()
    for f in range(frames):
        t0 = time.perf_counter()
        img = cv2.imdecode(np.frombuffer(raw[f % len(raw)], np.uint8), cv2.IMREAD_COLOR)
        t1 = time.perf_counter()
        x, r, pad = preprocess(img)
        t2 = time.perf_counter()
        out = sess.run(None, {name: x})[0]
        t3 = time.perf_counter()
        xyxy, _, _ = postprocess(out, r, pad, img.shape)
        t4 = time.perf_counter()
        dets += len(xyxy)
        for k, v in zip(t, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            t[k] += v
    wall = time.perf_counter() - t_start
    res = {k + "_ms": v * 1000 / frames for k, v in t.items()}
    res.update({"fps": frames / wall, "frames": frames, "detections_per_frame": dets / frames})
    print(json.dumps(res))


if __name__ == "__main__":
    main(sys.argv[1:])
