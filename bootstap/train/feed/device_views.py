"""`augment.device=cuda`: the data side ships source crops + view parameters, the device renders.

The CPU side (`prepare_real_deferred`, called by `BatchMaker.next_batch`) decodes, resizes the
teacher view and samples the student view's parameters exactly as `prepare_real` does (same
generator draws, same teacher->student matrices), but cuts out the source crop the view reads
instead of warping and JPEG-coding it. `render_student_views` runs in the training process on
the batch just before the step: warp + JPEG in torch on the GPU (`augment.device_view`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from augment import ViewPipeline
from augment.device_view import render_device, render_views, view_crop
from bootstap.train.feed.batch_types import Batch, RealBatch, StudentSource
from model.frames import resize_frames, to_model_range
from model.refine import refine_view


def prepare_real_deferred(frames: np.ndarray, image_size: tuple[int, int], pipeline: ViewPipeline,
                          rng: np.random.Generator, valid: np.ndarray | None = None, refine_side: int = 0) -> dict:
    """`prepare_real` without the student render: teacher view, source crop, its matrices, labels."""
    teacher = resize_frames(frames, image_size)
    params = pipeline.sample(rng, frames.shape[1:3], len(frames))
    matrices = params.matrices_from(image_size)
    ok = bool(np.isfinite(matrices).all()) and tuple(params.out_size) == tuple(image_size)
    if ok:
        crop, crop_mats = view_crop(frames, params)
    else:  # weight 0: a plain resize of the teacher frames stands in, nothing non-finite propagates
        crop, crop_mats = teacher, np.broadcast_to(np.eye(3), (len(frames), 3, 3)).copy()
        matrices = np.broadcast_to(np.eye(3), matrices.shape).copy()
    q = np.full(len(frames), -1) if params.jpeg_quality is None else np.asarray(params.jpeg_quality)
    frame_valid = np.ones(len(frames), bool) if valid is None else np.asarray(valid, bool)
    out = {"teacher": teacher, "crop": crop, "crop_matrices": crop_mats, "quality": q.astype(np.int64),
           "matrices": matrices.astype(np.float32), "weight": float(ok), "frame_valid": frame_valid,
           "antialias": params.antialias}
    if refine_side:
        out["refine"] = refine_view(frames, refine_side)
    return out


def deferred_real_batch(items: list[dict], image_size: tuple[int, int]) -> RealBatch:
    src = StudentSource(crops=[torch.from_numpy(i["crop"]) for i in items],
                        matrices=torch.from_numpy(np.stack([i["crop_matrices"] for i in items])),
                        quality=torch.from_numpy(np.stack([i["quality"] for i in items])),
                        out_size=tuple(image_size), antialias=bool(items[0]["antialias"]))
    return RealBatch(teacher_video=to_model_range(np.stack([i["teacher"] for i in items])), student_video=None,
                     matrices=torch.from_numpy(np.stack([i["matrices"] for i in items])),
                     weight=torch.tensor([i["weight"] for i in items], dtype=torch.float32),
                     frame_valid=torch.from_numpy(np.stack([i["frame_valid"] for i in items])),
                     student_source=src)


def render_student_views(batch: Batch, augment_device: str, device: torch.device | None = None) -> Batch:
    """Fill in `student_video` of a deferred real batch on `augment_device` (cuda, else the CPU with a
    warning); the result lands on `device` (default: the teacher video's device)."""
    r = batch.real
    if r is None or r.student_source is None:
        return batch
    s = r.student_source
    where = render_device(augment_device)
    views = render_views(s.crops, s.matrices.cpu().numpy(),
                         s.quality.cpu().numpy(), s.out_size, s.antialias, device=where)
    target = r.teacher_video.device if device is None else device
    student = views.to(target).float().div_(127.5).sub_(1.0)  # model.frames.to_model_range, on the device
    return Batch(dataclasses.replace(r, student_video=student, student_source=None), batch.syn)
