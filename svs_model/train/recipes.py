"""Training hyper-parameters as frozen dataclasses, with named recipes.

``paper``: the authors' numbers (paper Sec. 3.2-3.4 and 4.2; docs/method.md) where published; the rest is marked.
``tiny``: what trains the ``tiny`` model preset on 2 CPU cores in about 90 minutes, the
four synth stages, on pre-rendered SVS-Synth scenes, plus three real-photo stages with
``--real``. ``mobile``: the real-photo chain of the default model. It uses Adam everywhere: a few thousand
steps of SGD at the paper's learning rates barely move narrow, randomly initialised
networks (no ImageNet VGG here), while Adam's per-parameter step size converges in that
budget without per-layer tuning.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from svs_model.config import check_preset_name
from svs_model.errors import SVSError

STAGES = ("vsn", "smn", "e2e")
DATA_CHOICES = ("synth-driving", "synth-flying", "kitti-raw", "kitti2015", "sceneflow", "real-pairs")
PROXY_FILTERS = ("none", "depth-hints")
LABEL_SOURCES = ("sgbm", "teacher")


@dataclass(frozen=True)
class OptimizerRecipe:
    """Optimiser + step schedule. The learning rate is ``lr * gamma ** k`` where k counts
    the milestones already passed, after a linear warm-up over ``warmup_steps``.

    adam_eps: Adam's epsilon (Caffe's ``delta``), used only when ``name`` is ``adam``.
    bias_lr_mult / bias_decay_mult: Caffe's ``lr_mult`` / ``decay_mult`` of the bias
        parameters (every ``*.bias``): their learning rate is ``lr * bias_lr_mult`` and
        their weight decay ``weight_decay * bias_decay_mult``. At 1 / 1 all parameters
        form one optimiser group, as before these fields existed.
    """

    name: str = "adam"  # "sgd" | "adam"
    lr: float = 1e-4
    momentum: float = 0.9
    weight_decay: float = 0.0
    betas: tuple[float, float] = (0.9, 0.999)
    milestones: tuple[int, ...] = ()
    gamma: float = 0.5
    warmup_steps: int = 0
    adam_eps: float = 1e-8
    bias_lr_mult: float = 1.0
    bias_decay_mult: float = 1.0


@dataclass(frozen=True)
class StageRecipe:
    """One training stage.

    name: the output sub-folder (``tiny-vsn``) and checkpoint name.
    stage: ``vsn`` | ``smn`` | ``e2e``.
    data: default ``--data`` choice; num_scenes / val_scenes: SVS-Synth scenes in the
        training / held-out set (ignored for disk datasets).
    vsn_from / smn_from: names of earlier stages of the same recipe whose checkpoints
        initialise this one (``--vsn-from`` / ``--smn-from`` override them).
    loss_schedule: pyramid weights, ``e2e`` (0.1 .. 0.1, 0.2) or ``dispnet`` (coarse to fine).
    curriculum_steps: steps over which ``dispnet`` moves the weight to the finest level
        (0 = ``steps``).
    vsn_loss_weight: weight of the view-synthesis loss in the e2e stage (paper: 0.01).
    grad_clip: max global gradient norm, or 0 for none.
    crop_wh: smn stage: random crops of the SMN-size frame (None: the whole frame).
    augment: strength of the photometric augmentation (``photometric_augment``; 0 = off).
    mix: ``real-pairs`` stages: SVS-Synth sets mixed in, as (data, number of scenes).
    real_repeat: how many times the real training pairs are listed beside ``mix``.
    photometric_weight / smoothness_weight: weights of the self-supervised reconstruction
        and edge-aware smoothness terms on the finest disparity (0 = off).
    proxy_filter: ``none`` (every valid SGBM proxy pixel is a label) or ``depth-hints``
        (only where the proxy rebuilds the left view better than the prediction).
    flip_swap: ``real-pairs`` stages: also train on each real pair mirrored with its views
        swapped (the right view as a left view, with its own proxy labels).
    crop_jitter: vsn / e2e stages: widen the resize range by this and crop anywhere in the
        frame (not only the centre), so one rig's horizon row is not learned as a depth cue.
    sequence_balance: ``real-pairs`` stages: resample the real sequences by the square root
        of their size ratio (``sqrt_balanced_indices``), so one long drive does not drown the
        other rigs' pairs.
    labels: ``real-pairs`` stages: ``sgbm`` (SGBM proxies) or ``teacher`` (a stereo teacher's
        dense maps from ``--teacher DIR`` where a pair has them, SGBM proxies elsewhere).
    vsn_disparity_weight: vsn stage: weight of an L1 term between the VSN's expected
        disparity and the labels (teacher or ground truth; 0 = the paper's view synthesis only).
    fov_crop: canonical presets, vsn / e2e: probability of training on a random window of
        the photo with its own intrinsics (a narrower camera), padded in the canonical frame.
    imagenet_init: vsn stage from scratch: start a MobileNetV2 encoder from ``--imagenet FILE``.
    synth_rig: the SVS-Synth ``mix`` scenes' camera: ``kitti`` or ``varied`` (a rig drawn per
        scene: focal, baseline, height, pitch, principal point).
    known_camera: ``real-pairs`` stages: train only on pairs whose camera is known (a
        calibration file, or KITTI's frame shape); a mono network cannot learn from a rig of
        unknown focal length and baseline.
    hold_out: ``real-pairs`` stages: frame ranges held out for validation instead of the
        last frames of the sequences they name (``SEQUENCE:FIRST-LAST``, ``FrameRange``).
    matching_weight: smn stage, SMNs with ``match_hint``: weight of the L1 between the
        correlation's soft-argmin and the labels (an explicit matching loss on the features).
    true_right_weight: e2e stage: weight of the SMN's multi-scale loss on the true right
        view (the pair's own), beside the loss on the synthetic one, so that matching real
        views is not unlearnt while the SMN adapts to the VSN's renders.
    memory_cache_gb: ``real-pairs`` stages: keep up to this many GB of decoded, labelled
        real pairs in memory (0: read every sample from disk).
    imagenet_init also starts an SMN's MobileNetV2 feature tower (``features="mobilenet_v2"``)
    in the smn stage.

    Fields no recipe sets, and why each stays: ``curriculum_steps`` (``override`` sets it to
    the stage's steps), ``vsn_loss_weight`` (the paper's 0.01, docs/method.md, written once),
    ``val_scenes`` (the held-out SVS-Synth set's size); ``ckpt_minutes``,
    ``photometric_weight``, ``proxy_filter``, ``crop_jitter`` and ``sequence_balance`` are
    what ``svs train``'s options of those names set (the variants of docs/results.md stay
    reproducible); every checkpoint's config.json records them under "recipe".
    """

    name: str
    stage: str
    data: str
    steps: int
    batch_size: int
    optimizer: OptimizerRecipe = field(default_factory=OptimizerRecipe)
    num_scenes: int = 200
    val_scenes: int = 8
    vsn_from: str | None = None
    smn_from: str | None = None
    loss_schedule: str = "e2e"
    curriculum_steps: int = 0
    vsn_loss_weight: float = 0.01
    grad_clip: float = 0.0
    num_workers: int = 0
    log_every: int = 10
    ckpt_every: int = 200
    ckpt_minutes: float = 5.0  # also save the resumable state this often (wall clock)
    sample_every: int = 200
    crop_wh: tuple[int, int] | None = None
    augment: float = 0.0
    mix: tuple[tuple[str, int], ...] = ()
    real_repeat: int = 1
    photometric_weight: float = 0.0
    smoothness_weight: float = 0.0
    proxy_filter: str = "none"
    flip_swap: bool = False
    crop_jitter: float = 0.0
    sequence_balance: bool = False
    labels: str = "sgbm"
    vsn_disparity_weight: float = 0.0
    fov_crop: float = 0.0
    imagenet_init: bool = False
    synth_rig: str = "kitti"
    known_camera: bool = False
    hold_out: tuple[str, ...] = ()
    matching_weight: float = 0.0
    true_right_weight: float = 0.0
    memory_cache_gb: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Recipe:
    """A preset's stages in the order ``svs train recipe`` runs them."""

    preset: str
    stages: tuple[StageRecipe, ...]
    # SVS-Synth render size of the on-disk scene cache; None = the SMN input size.
    cache_size_wh: tuple[int, int] | None = None

    def stage(self, stage: str, data: str | None = None) -> StageRecipe:
        """The stage named ``stage``, else the stage of kind ``stage`` that trains on
        ``data`` (tiny smn on synth-driving -> tiny-smn), else the first of that kind."""
        for s in self.stages:
            if s.name == stage:
                return s
        kind = [s for s in self.stages if s.stage == stage]
        if not kind:
            raise SVSError(f"recipe {self.preset!r} has no stage {stage!r}")
        return next((s for s in kind if s.data == data), kind[0])


_PAPER_SGD_WD = 5e-4
MATCH_STEPS = 5000
REAL_SMN_STEPS, REAL_VSN_STEPS, REAL_E2E_STEPS = 4000, 1500, 1200

RECIPES: dict[str, Recipe] = {
    "paper": Recipe(
        preset="paper",
        stages=(
            # The authors' ViewSyn solver: batch 2, SGD lr 2e-4 momentum 0.9 wd 5e-4, ``step``
            # policy (stepsize 80k, gamma 0.5: x0.5 at 80k and again at 160k), 200k iterations;
            # biases at lr_mult 2 / decay_mult 0. Their BN stage (``--batchnorm --optimizer
            # adam``) runs Adam with delta 1e-4 (docs/method.md, "Training").
            StageRecipe(name="paper-vsn", stage="vsn", data="kitti-raw", steps=200_000, batch_size=2,
                        optimizer=OptimizerRecipe(name="sgd", lr=2e-4, momentum=0.9,
                                                  weight_decay=_PAPER_SGD_WD, milestones=(80_000, 160_000),
                                                  adam_eps=1e-4, bias_lr_mult=2.0, bias_decay_mult=0.0),
                        num_workers=2, log_every=50, ckpt_every=5000, sample_every=2000),
            # paper Sec. 4.2 (Pang et al.; DispNet): Adam (0.9, 0.999) lr 1e-4, halved every 200k from 400k.
            # Iterations and batch are DispNet's (1.4M is not in the paper; batch 4 as in DispNet).
            # Biases: decay_mult 0 as in the authors' stereo prototxt (lr_mult 1).
            StageRecipe(name="paper-smn", stage="smn", data="sceneflow", steps=1_400_000, batch_size=4,
                        optimizer=OptimizerRecipe(name="adam", lr=1e-4, betas=(0.9, 0.999),
                                                  milestones=(400_000, 600_000, 800_000, 1_000_000, 1_200_000),
                                                  bias_decay_mult=0.0),
                        loss_schedule="dispnet", num_workers=2, log_every=50, ckpt_every=5000,
                        sample_every=2000),
            # The authors' svs solver: SGD lr 5e-5 momentum 0.9 wd 5e-4; iterations are not published.
            StageRecipe(name="paper-e2e", stage="e2e", data="kitti-raw", steps=50_000, batch_size=2,
                        optimizer=OptimizerRecipe(name="sgd", lr=5e-5, momentum=0.9, weight_decay=_PAPER_SGD_WD,
                                                  bias_decay_mult=0.0),
                        vsn_from="paper-vsn", smn_from="paper-smn", num_workers=2, log_every=50,
                        ckpt_every=5000, sample_every=2000),
        ),
    ),
    # Step counts from timing probes on 2 cores: VSN 0.52 s/step at batch 8, SMN 0.48 s/step
    # at batch 4, e2e 0.43 s/step at batch 2, the matching stage 0.73 s/step at batch 8 on
    # one core; SVS-Synth ~0.3 s per 640x192 scene -> ~8 min of rendering + ~80 min of
    # training (the matching stage alone ~60).
    "tiny": Recipe(
        preset="tiny",
        stages=(
            StageRecipe(name="tiny-vsn", stage="vsn", data="synth-driving", steps=1200, batch_size=8,
                        optimizer=OptimizerRecipe(name="adam", lr=1e-3, milestones=(800,), warmup_steps=50),
                        num_scenes=600, grad_clip=10.0),
            # The e2e pyramid weights from step 0: DispNet's curriculum would leave the
            # full-resolution level (the output) untrained for most of a 1000-step run.
            # Matching first, on flying objects where appearance is no cue: the earlier
            # 1000-step flying stage (full frames, batch 4) left the SMN at D1 83 % on held-out
            # flying scenes, having learned the driving world's layout rather than matching.
            # 5000 steps on 384x128 crops bring it to 42.8 %, and the driving stage after it
            # from 29.0 % to 15.5 % (held-out, true right view).
            StageRecipe(name="tiny-smn-match", stage="smn", data="synth-flying", steps=MATCH_STEPS, batch_size=8,
                        optimizer=OptimizerRecipe(name="adam", lr=1e-3, milestones=(3500, 4500), warmup_steps=100),
                        num_scenes=1000, grad_clip=10.0, crop_wh=(384, 128), augment=0.5,
                        ckpt_every=250, log_every=20),
            StageRecipe(name="tiny-smn", stage="smn", data="synth-driving", steps=600, batch_size=4,
                        optimizer=OptimizerRecipe(name="adam", lr=5e-4, milestones=(400,)),
                        num_scenes=600, smn_from="tiny-smn-match", grad_clip=10.0),
            StageRecipe(name="tiny-e2e", stage="e2e", data="synth-driving", steps=750, batch_size=2,
                        optimizer=OptimizerRecipe(name="adam", lr=1e-4, milestones=(500,)),
                        num_scenes=600, vsn_from="tiny-vsn", smn_from="tiny-smn", grad_clip=10.0),
            # The real-photo chain (``--real DIR``): the real pairs (and their flip-and-swap
            # copies) with SGBM proxy labels, mixed with both synth sets, on 384x128 crops with
            # strong photometric augmentation, from the matching stage.
            # Proxies alone beat proxies + Depth Hints + photometric reconstruction on the
            # held-out Karlsruhe frames (docs/results.md, "Real photos"); that variant is
            # ``--proxy-filter depth-hints --photometric-weight 1``.
            StageRecipe(name="tiny-real-smn", stage="smn", data="real-pairs", steps=REAL_SMN_STEPS, batch_size=6,
                        optimizer=OptimizerRecipe(name="adam", lr=3e-4, milestones=(int(REAL_SMN_STEPS * 0.8),),
                                                  warmup_steps=50),
                        smn_from="tiny-smn-match", grad_clip=10.0, crop_wh=(384, 128), augment=1.0,
                        mix=(("synth-flying", 1000), ("synth-driving", 600)), real_repeat=4, flip_swap=True,
                        smoothness_weight=0.05, ckpt_every=100, log_every=20),
            # The real VSN and e2e stages list the real pairs once beside 600 driving scenes:
            # of seven VSN variants (docs/results.md, "Real photos") that had the lowest mean mono D1
            # against proxies over the held-out Karlsruhe frames and the held-out KITTI
            # testing pairs; five repeats, sequence balancing and crop jitter learned the
            # Karlsruhe rig at the cost of KITTI.
            StageRecipe(name="tiny-real-vsn", stage="vsn", data="real-pairs", steps=REAL_VSN_STEPS, batch_size=8,
                        optimizer=OptimizerRecipe(name="adam", lr=3e-4, milestones=(int(REAL_VSN_STEPS * 0.7),)),
                        vsn_from="tiny-e2e", grad_clip=10.0, mix=(("synth-driving", 600),), real_repeat=1,
                        ckpt_every=100, log_every=20),
            StageRecipe(name="tiny-real-e2e", stage="e2e", data="real-pairs", steps=REAL_E2E_STEPS, batch_size=2,
                        optimizer=OptimizerRecipe(name="adam", lr=5e-5, milestones=(int(REAL_E2E_STEPS * 0.7),)),
                        vsn_from="tiny-real-vsn", smn_from="tiny-real-smn", grad_clip=10.0,
                        mix=(("synth-driving", 600),), real_repeat=1, ckpt_every=100, log_every=20),
        ),
    ),
}


def get_recipe(preset: str) -> Recipe:
    check_preset_name(preset, RECIPES)
    return RECIPES[preset]


OPTIMIZERS = ("sgd", "adam")


def override(stage: StageRecipe, steps: int | None = None, batch_size: int | None = None,
             lr: float | None = None, data: str | None = None, optimizer: str | None = None,
             photometric_weight: float | None = None, proxy_filter: str | None = None,
             crop_jitter: float | None = None, real_repeat: int | None = None,
             sequence_balance: bool | None = None) -> StageRecipe:
    """The stage with the CLI's overrides applied (None keeps the recipe's value). A new
    ``optimizer`` keeps the schedule (milestones, warm-up) and the weight decay."""
    if steps is not None and steps < 1:
        raise SVSError(f"--steps must be >= 1, got {steps}")
    if batch_size is not None and batch_size < 1:
        raise SVSError(f"--batch-size must be >= 1, got {batch_size}")
    if lr is not None and not lr > 0:
        raise SVSError(f"--lr must be > 0, got {lr}")
    if data is not None and data not in DATA_CHOICES:
        raise SVSError(f"unknown --data {data!r}; choose one of {', '.join(DATA_CHOICES)}")
    if optimizer is not None and optimizer not in OPTIMIZERS:
        raise SVSError(f"unknown --optimizer {optimizer!r}; choose one of {', '.join(OPTIMIZERS)}")
    if photometric_weight is not None and not photometric_weight >= 0:
        raise SVSError(f"--photometric-weight must be >= 0, got {photometric_weight}")
    if proxy_filter is not None and proxy_filter not in PROXY_FILTERS:
        raise SVSError(f"unknown --proxy-filter {proxy_filter!r}; choose one of {', '.join(PROXY_FILTERS)}")
    if crop_jitter is not None and not 0 <= crop_jitter <= 2:
        raise SVSError(f"--crop-jitter must be in [0, 2], got {crop_jitter}")
    if real_repeat is not None and real_repeat < 1:
        raise SVSError(f"--real-repeat must be >= 1, got {real_repeat}")
    fields = {"photometric_weight": photometric_weight, "proxy_filter": proxy_filter, "crop_jitter": crop_jitter,
              "real_repeat": real_repeat, "sequence_balance": sequence_balance}
    stage = replace(stage, **{k: v for k, v in fields.items() if v is not None})
    opt = stage.optimizer if optimizer is None else replace(stage.optimizer, name=optimizer)
    opt = opt if lr is None else replace(opt, lr=lr)
    # Milestones, warm-up and the DispNet curriculum stay in absolute steps, so a run cut
    # short with --steps k and resumed with --steps 2k replays a 2k-step run exactly.
    return replace(stage, optimizer=opt,
                   steps=steps or stage.steps, batch_size=batch_size or stage.batch_size,
                   data=data or stage.data, curriculum_steps=stage.curriculum_steps or stage.steps)


MOBILE_SMN_STEPS, MOBILE_VSN_STEPS, MOBILE_E2E_STEPS = 1500, 1000, 400

# ``mobile``: the real-photo chain of issue 19. Every stage sees the canonical camera; the
# real pairs carry the teacher's dense labels (``--teacher DIR``), SGBM proxies where a pair
# has none. Run with ``svs train recipe --preset mobile --real DIR... --teacher DIR
# --imagenet FILE``; it starts from the tiny recipe's synth matching stage.
RECIPES["mobile"] = Recipe(
    preset="mobile",
    stages=(
        # Stereo: matching learnt on synth, adapted to real pairs with dense labels.
        StageRecipe(name="mobile-real-smn", stage="smn", data="real-pairs", steps=MOBILE_SMN_STEPS, batch_size=6,
                    optimizer=OptimizerRecipe(name="adam", lr=3e-4, milestones=(int(MOBILE_SMN_STEPS * 0.8),),
                                              warmup_steps=50),
                    smn_from="tiny-smn-match", grad_clip=10.0, crop_wh=(384, 128), augment=1.0,
                    mix=(("synth-flying", 400), ("synth-driving", 300)), real_repeat=4, flip_swap=True,
                    labels="teacher", ckpt_every=100, log_every=20),
        # Mono: the ImageNet MobileNetV2 VSN, view synthesis plus the labels' disparity on its
        # softmax (a dense teacher is a far stronger signal than the view loss in a 2-core budget).
        # Weight 10: the view loss in Caffe units starts near 54, the disparity L1 near 5 px.
        StageRecipe(name="mobile-real-vsn", stage="vsn", data="real-pairs", steps=MOBILE_VSN_STEPS, batch_size=6,
                    optimizer=OptimizerRecipe(name="adam", lr=3e-4, milestones=(int(MOBILE_VSN_STEPS * 0.7),),
                                              warmup_steps=50),
                    grad_clip=10.0, mix=(("synth-driving", 300),), real_repeat=2, flip_swap=True,
                    labels="teacher", vsn_disparity_weight=10.0, fov_crop=0.3, augment=0.5, imagenet_init=True,
                    synth_rig="varied", known_camera=True, ckpt_every=100, log_every=20),
        # End to end, the teacher's disparity as the dense supervision of mono disparity.
        StageRecipe(name="mobile-real-e2e", stage="e2e", data="real-pairs", steps=MOBILE_E2E_STEPS, batch_size=2,
                    optimizer=OptimizerRecipe(name="adam", lr=5e-5, milestones=(int(MOBILE_E2E_STEPS * 0.7),)),
                    vsn_from="mobile-real-vsn", smn_from="mobile-real-smn", grad_clip=10.0,
                    mix=(("synth-driving", 300),), real_repeat=2, flip_swap=True, labels="teacher",
                    fov_crop=0.3, augment=0.5, synth_rig="varied", known_camera=True, ckpt_every=100,
                    log_every=20),
    ),
)

# ``mobile2``: real photos, take 3 (issue 25). Three times the real data (the KITTI 2015
# training frames with their ground truth, two more odometry drives), ground truth where it
# exists and the teacher elsewhere, a stereo network whose features start from ImageNet and
# whose correlation is supervised as a matcher. KITTI 2015 frames 107-149 (22 frames, the
# last runs by frame id) are the validation set with ground truth; the other held-out sets
# are the last frames of each sequence and ``--val-root`` folders.
KITTI2015_VAL = "kitti2015_train:000107-000149"
MOBILE2_SMN_STEPS, MOBILE2_VSN_STEPS, MOBILE2_E2E_STEPS = 2400, 1500, 600
RECIPES["mobile2"] = Recipe(
    preset="mobile2",
    stages=(
        StageRecipe(name="mobile2-smn", stage="smn", data="real-pairs", steps=MOBILE2_SMN_STEPS, batch_size=6,
                    optimizer=OptimizerRecipe(name="adam", lr=5e-4, milestones=(int(MOBILE2_SMN_STEPS * 0.6),
                                                                                int(MOBILE2_SMN_STEPS * 0.85)),
                                              warmup_steps=100),
                    grad_clip=10.0, crop_wh=(384, 128), augment=1.0, mix=(("synth-flying", 400),), real_repeat=2,
                    flip_swap=True, labels="teacher", imagenet_init=True, matching_weight=0.5,
                    hold_out=(KITTI2015_VAL,), memory_cache_gb=3.0, ckpt_every=200, log_every=20),
        # Mono: the shipped ImageNet VSN continued on all known-camera pairs.
        StageRecipe(name="mobile2-vsn", stage="vsn", data="real-pairs", steps=MOBILE2_VSN_STEPS, batch_size=6,
                    optimizer=OptimizerRecipe(name="adam", lr=2e-4, milestones=(int(MOBILE2_VSN_STEPS * 0.7),),
                                              warmup_steps=50),
                    vsn_from="mobile-real-vsn", grad_clip=10.0, mix=(("synth-driving", 300),), real_repeat=2,
                    flip_swap=True, labels="teacher", vsn_disparity_weight=10.0, fov_crop=0.3, augment=0.5,
                    synth_rig="varied", known_camera=True, hold_out=(KITTI2015_VAL,), memory_cache_gb=3.0,
                    ckpt_every=100, log_every=20),
        StageRecipe(name="mobile2-e2e", stage="e2e", data="real-pairs", steps=MOBILE2_E2E_STEPS, batch_size=2,
                    optimizer=OptimizerRecipe(name="adam", lr=5e-5, milestones=(int(MOBILE2_E2E_STEPS * 0.7),)),
                    vsn_from="mobile2-vsn", smn_from="mobile2-smn", grad_clip=10.0,
                    mix=(("synth-driving", 300),), real_repeat=2, flip_swap=True, labels="teacher",
                    fov_crop=0.3, augment=0.5, synth_rig="varied", known_camera=True, true_right_weight=1.0,
                    hold_out=(KITTI2015_VAL,), memory_cache_gb=3.0, ckpt_every=100, log_every=20),
    ),
)
