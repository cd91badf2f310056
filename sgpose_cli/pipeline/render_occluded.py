"""`sgpose render-occluded` as a step: one unit per chunk of images, written under temporary
names and renamed when complete, so a killed run resumes at the first incomplete chunk."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from sgpose_cli import backgrounds as bgs
from sgpose_cli.bop import io
from sgpose_cli.bop.names import check_plain_name
from sgpose_cli.errors import InvalidInputError, UsageError
from sgpose_cli.generate import layout
from sgpose_cli.generate.compose import render_frame
from sgpose_cli.generate.config import GenerateConfig
from sgpose_cli.generate.shadows import draw_shadow
from sgpose_cli.generate.supersample import supersampled
from sgpose_cli.generate.writer import ChunkFiles, overlapped, write_frame, write_tables
from sgpose_cli.pipeline.common import StepContext, StepRun, as_path
from sgpose_cli.pipeline.reconstruct import object_ids
from sgpose_cli.splat.instances import render_instances
from sgpose_cli.splat.object_gaussian import ObjectGaussian, load_object
from sgpose_cli.steps.atomic import atomic_dir
from sgpose_cli.steps.config import resolve_checked, save_run_config
from sgpose_cli.steps.engine import Unit
from sgpose_cli.views.views_file import load_views, views_path


def views_camera(doc: dict) -> tuple[np.ndarray, int, int]:
    """K and image size of a views file's dataset (its camera.json, else the first image)."""
    K = np.asarray(doc["selected"][0]["cam_K"], float).reshape(3, 3)
    cam = Path(doc["dataset"]) / "camera.json"
    if cam.is_file():
        c = io.load_camera(cam)
        return K, int(c["width"]), int(c["height"])
    img = io.read_image(Path(doc["dataset"]) / doc["selected"][0]["rgb"])
    return K, img.shape[1], img.shape[0]


class SceneSource:
    """The SceneSpec of every image index, reproducible from the seed alone."""

    def __init__(self, ws: Path, cfg: GenerateConfig, objects: dict[int, ObjectGaussian],
                 poses: Path | None, bg_files: list[Path] | None = None,
                 real: bgs.RealBackgrounds | None = None):
        self.cfg, self.objects, self.bg_files, self.real = cfg, objects, bg_files, real
        if cfg.layout == "split":
            if poses is None:
                raise UsageError("--layout split needs --poses DIR/train_pbr")
            self.scenes = layout.split_scenes(poses, set(objects))[:cfg.n]
            self.n = len(self.scenes)
            return
        docs = object_views(ws, list(objects))
        self.ranges = {o: layout.view_range(d) for o, d in docs.items()}
        self.K, self.w, self.h = views_camera(next(iter(docs.values())))
        self.n = cfg.n

    def __call__(self, index: int, rng: np.random.Generator) -> layout.SceneSpec:
        cfg, objs = self.cfg, list(self.objects.values())
        if cfg.layout == "split":
            return self.scenes[index]
        if cfg.layout == "sphere":
            o = objs[index % len(objs)]
            return layout.sphere(o, self.ranges[o.obj_id], self.K, self.w, self.h, rng)
        views = ([self.ranges[o.obj_id].dirs for o in objs] if cfg.viewpoints == "views"
                 else None)
        return layout.tabletop(objs, layout.merged(list(self.ranges.values())), self.K, self.w,
                               self.h, rng, cfg.distractors, n_front=cfg.front_occluders,
                               front_prob=cfg.front_prob, views=views,
                               jitter=math.radians(cfg.view_jitter_deg))

    def background(self, rng: np.random.Generator, width: int, height: int
                   ) -> tuple[np.ndarray, tuple | None]:
        """An (H,W,3) uint8 background and the (scene, im_id) of the real view it was cut
        from (None): with `--backgrounds views` a view_bg_ratio share are crops of the
        reconstruction views around their objects; else crops of the --backgrounds images,
        else procedural."""
        if self.real is not None and rng.random() < self.cfg.view_bg_ratio:
            got = self.real.draw(rng, width, height)
            if got is not None:
                return got
        if self.bg_files:
            return bgs.from_folder(self.bg_files, rng, width, height), None
        return bgs.procedural(rng, width, height), None


STAGES = ("layout_s", "background_s", "render_s", "masks_s", "xyz_s", "write_s")


def render_images(source: SceneSource, first: int, count: int, seed: tuple[int, ...],
                  files: ChunkFiles, progress: Callable[[int, int, int], None] | None = None,
                  renderer: Callable = render_instances) -> dict:
    """Images first..first+count-1 of source as image ids 0..count-1: layout, background and
    render here, encoding and writing (into `files`) on the writer thread one image behind.
    Image i draws from the generator (*seed, i). Returns the summed seconds of every stage and
    the instance, surfel and pair counts; progress(done, count, instances) after each image."""
    cfg = source.cfg
    st: dict = {**dict.fromkeys(STAGES, 0.0), "instances": 0, "surfels": 0, "pairs": 0,
                "sources": set()}
    renderer = supersampled(cfg.supersample, renderer)

    def write(*args) -> None:
        t0 = time.perf_counter()
        write_frame(*args)
        st["write_s"] += time.perf_counter() - t0      # read only after the thread is joined

    with overlapped() as submit:
        for im_id in range(count):
            t0 = time.perf_counter()
            rng = np.random.default_rng([*seed, im_id])
            spec = source(first + im_id, rng)
            t1 = time.perf_counter()
            bg, key = source.background(rng, spec.width, spec.height)
            if key is not None:
                st["sources"].add(key)
            st["layout_s"] += t1 - t0
            st["background_s"] += time.perf_counter() - t1
            shadow = (draw_shadow(np.random.default_rng([*seed, im_id, 1]), spec.height,
                                  cfg.shadow_prob, cfg.shadow_strength)
                      if cfg.layout == "tabletop" else None)
            frame = render_frame(spec, source.objects, rng, bg, cfg.light_jitter,
                                 cfg.noise_sigma, renderer, shadow)
            submit(write, files, im_id, frame, spec)
            for k in ("render_s", "masks_s", "xyz_s"):
                st[k] += frame.times[k]
            st["instances"] += len(frame.instances)
            st["surfels"] += frame.n_surfels
            st["pairs"] += frame.n_pairs
            if progress:
                progress(im_id + 1, count, st["instances"])
    return st


def chunk_files(cfg: GenerateConfig, scene_dir: Path, xyz_dir: Path) -> ChunkFiles:
    """Where and how a chunk of this config writes its files."""
    return ChunkFiles(scene_dir, xyz_dir, cfg.image_format, cfg.jpg_quality, cfg.depth_scale)


def render_chunk(ws: Path, source: SceneSource, chunk: int, ctx: StepContext) -> dict:
    """Render and write one chunk; returns counts and summed stage times (s)."""
    cfg = source.cfg
    first = chunk * cfg.chunk_size
    count = min(cfg.chunk_size, source.n - first)
    label = f"render-occluded {cfg.split}/{chunk:06d}"
    out = io.BopDataset(ws, must_exist=False)
    with atomic_dir(out.scene_dir(cfg.split, chunk)) as tmp, \
            atomic_dir(out.xyz_crop_dir(cfg.split, chunk)) as xtmp:
        files = chunk_files(cfg, tmp, xtmp)
        st = render_images(source, first, count, (cfg.seed, chunk), files,
                           lambda i, n, k: ctx.progress(label, i, n, f"{k} instances"))
        write_tables(files)
        if source.real is not None:       # what train-pose lists as trained-on real images
            bgs.write_sources(tmp, st["sources"])
    extra = {"view_backgrounds": len(st["sources"])} if source.real is not None else {}
    return {"images": count, "instances": st["instances"], **extra,
            **{k: round(st[k], 3) for k in STAGES}}


def object_views(ws: Path, obj_ids: list[int]) -> dict[int, dict]:
    """Each object's views document (exit 3 naming a missing views file)."""
    docs = {}
    for o in obj_ids:
        vf = views_path(ws, o)
        if not vf.is_file():
            raise InvalidInputError(vf, f"views file of object {o} is missing: `sgpose "
                                        f"select-views --obj {o}` writes it")
        docs[o] = load_views(vf)
    return docs


def view_backgrounds(ws: Path, obj_ids: list[int]) -> bgs.RealBackgrounds:
    """The reconstruction views of the objects (their views files) as background sources,
    each with the visible boxes of every instance its scene_gt_info.json annotates (exit 3
    naming a missing views file or scene_gt_info.json)."""
    images, seen = [], set()
    for doc in object_views(ws, obj_ids).values():
        ds = io.BopDataset(Path(doc["dataset"]))
        sc = int(doc["scene_id"])
        info = io.load_scene_gt_info(ds.scene_dir(doc["split"], sc) / "scene_gt_info.json")
        for r in doc["selected"]:
            key = (sc, int(r["im_id"]))
            if key not in seen:
                seen.add(key)
                boxes = [e["bbox_visib"] for e in info.get(key[1], [])]
                images.append((ds.root / r["rgb"], boxes, key))
    return bgs.RealBackgrounds(images)


def run_render_occluded(ctx: StepContext, objs: list[str], cli_values: dict,
                        poses: Path | None = None, backgrounds: Path | None = None,
                        eval_model: Path | None = None) -> StepRun:
    """Render the synthetic split of the reconstructed objects (config: CLI > env > toml)."""
    ws = ctx.workspace
    cfg = resolve_checked("render-occluded", GenerateConfig(), cli_values, ws, ctx.log)
    check_plain_name(cfg.split, "--split")
    ids = object_ids(ws, objs)
    objects = {o: load_object(ws, o) for o in ids}
    views_bg = backgrounds is not None and str(backgrounds) == "views"
    bg_files = bgs.list_images(backgrounds) if backgrounds is not None and not views_bg \
        else None
    source = SceneSource(ws, cfg, objects, poses, bg_files,
                         view_backgrounds(ws, ids) if views_bg else None)
    inputs = [o.path for o in objects.values()] + [views_path(ws, o) for o in ids
                                                   if views_path(ws, o).is_file()]
    # a chunk's images depend on their indices alone, not on how many images follow: the
    # chunk's own count stands in for n, so changing --n re-renders only the chunks it changes
    params = {**{k: v for k, v in dataclasses.asdict(cfg).items() if k != "n"}, "objects": ids,
              "poses": as_path(poses),
              "backgrounds": "views" if views_bg else as_path(backgrounds)}

    out = io.BopDataset(ws, must_exist=False)

    def unit(chunk: int) -> Unit:
        d = out.scene_dir(cfg.split, chunk)
        count = min(cfg.chunk_size, source.n - chunk * cfg.chunk_size)
        return Unit(f"{cfg.split}-{chunk:06d}", {**params, "chunk": chunk, "chunk_images": count},
                    inputs,
                    [d / "scene_gt.json", d / "scene_gt_info.json",
                     out.xyz_crop_dir(cfg.split, chunk)],
                    run=lambda: render_chunk(ws, source, chunk, ctx),
                    seed=cfg.seed)

    n_chunks = math.ceil(source.n / cfg.chunk_size)
    eng = ctx.engine("render-occluded")
    units = [unit(c) for c in range(n_chunks)]
    results = eng.run(units)
    outputs = {"split": str(ws / cfg.split), "xyz_crop": str(ws / "xyz_crop" / cfg.split)}
    if not ctx.dry_run:
        save_run_config(ws, "render-occluded", cfg, {"objects": ids})
        if eval_model is not None and eng.complete(units):    # every shard's chunks
            from sgpose_cli.metrics.generate_eval import score_split
            outputs["eval_model"] = score_split(ws, cfg.split, Path(eval_model), ids)
    return StepRun(results, outputs)
