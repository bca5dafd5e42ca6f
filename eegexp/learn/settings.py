"""The settings of the learning code, each declared once: the schema of conf/ takes these dataclasses as
the ``model`` and ``train`` sections, so their defaults are the config's (the paper's DenseNet121 and
schedule, 2.3), ``conf/model/*.yaml`` and ``conf/train/*.yaml`` only choose other values, and the stage
apps hand the library instances of them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from ..core.settings import setting
from .augment import AUGMENTS

PRECISIONS = ("auto", "fp32", "bf16")
# what runs a trained network (eegexp/learn/inference.py): PyTorch fp32 or bf16 autocast, ONNX Runtime fp32
# or static int8, OpenVINO at its default precision or int8 by NNCF
RUNTIMES = ("torch", "torch_bf16", "onnxruntime", "onnxruntime_int8", "openvino", "openvino_int8")
INT8_RUNTIMES = ("onnxruntime_int8", "openvino_int8")  # quantized: they need calibration inputs of training frames


@dataclass
class ModelSettings:
    """``model``: the network of a run (``model=densenet121``, ``model=seresnext50``)."""

    name: str  # the timm model; any timm model name works (conf/model/: the grid's two)
    arch: Optional[str] = setting(None)  # the grid's name for it (run folders); null: the timm name
    short: Optional[str] = setting(None)  # its abbreviation in Table 1; null: the arch
    pretrained_file: Optional[str] = setting(None)  # local ImageNet weights; none: random init with a warning

    def __post_init__(self) -> None:
        self.arch = self.arch or self.name
        self.short = self.short or self.arch


@dataclass
class TrainSettings:
    """``train``: the training schedule. The defaults are the paper's: MSE, Adam 1e-5, batch 10,
    300 epochs, the learning rate halved every 50."""

    epochs: int = setting(300, ge=1)
    batch_size: int = setting(10, ge=1)
    lr: float = setting(1.0e-5, gt=0)
    lr_step_epochs: int = setting(50, ge=1)
    lr_gamma: float = setting(0.5, gt=0, le=1)
    loss: str = setting("mse", choices=("mse",))
    val_fraction: float = setting(0.1, gt=0, lt=1)
    device: str = setting("auto")  # auto: cuda when there is one (with channels_last), else cpu
    precision: str = setting("auto", choices=PRECISIONS)  # auto: bf16 autocast where the chip has bf16 units
    channels_last: bool = setting(True)  # on a GPU
    max_steps_per_epoch: Optional[int] = setting(None, ge=1)
    augment: Optional[str] = setting(None, choices=AUGMENTS)  # the batches' colours (learn/augment.py); null: as they are
    dataset_dir: str = setting("")  # the training dataset (conf/train/*.yaml: the study's)
    seed: int = setting(0, ge=0)


ADAPT_MODES = ("adapted", "scratch", "reference")  # the variants of an adaptation (learn/adapt.py)
FREEZE = ("none", "bn", "backbone")  # what a fine-tuning keeps of the network it starts from (learn.loop.Start)


@dataclass
class AdaptSettings:
    """``adapt.method``: a trained run carried to another domain (learn/adapt.py). ``mode``: adapted (the
    source run fine-tuned on ``k`` manually labelled frames of the new domain), scratch (a new network on the
    same frames and schedule: what the source's weights are worth), reference (a new network on ``k`` frames,
    all where null, of the domain's generated labels, the train section's schedule: what plenty of labels
    reach). The schedule of adapted and scratch below."""

    mode: str = setting("adapted", choices=ADAPT_MODES)
    k: Optional[int] = setting(20, ge=1)  # labelled frames trained on; null: all there are (reference)
    freeze: str = setting("none", choices=FREEZE)  # adapted: what of the source stays (docs/results.md: Adaptation)
    epochs: int = setting(30, ge=1)
    batch_size: int = setting(4, ge=1)
    lr: float = setting(1.0e-4, gt=0)
    lr_step_epochs: int = setting(20, ge=1)
    lr_gamma: float = setting(0.5, gt=0, le=1)
    augment: Optional[str] = setting(None, choices=AUGMENTS)  # adapted and scratch, as train.augment
    val_fraction: float = setting(0.2, gt=0, lt=1)
    seed: int = setting(0, ge=0)  # which frames are drawn (nested: the first k of one order) and the batches
