"""Optional learned matchers from kornia, loaded only from weight files the user names.

``lightglue-disk``, ``lightglue-aliked``
    DISK or ALIKED keypoints matched by LightGlue. ``weights`` is one file holding both
    networks (``{"extractor": ..., "matcher": ...}``, or flat keys prefixed ``extractor.``
    and ``matcher.``), or two files joined by ``os.pathsep``: the extractor's (e.g. DISK's
    ``depth-save.pth``, ``aliked-n16.pth``) then LightGlue's (``disk_lightglue.pth``).
``loftr``
    kornia's LoFTR with a LoFTR checkpoint (e.g. ``outdoor_ds.ckpt``). EfficientLoFTR
    checkpoints are not supported: their network (RepVGG backbone) is another
    architecture, whose tensors do not fit kornia's LoFTR (checked: 114 missing and 367
    unexpected keys); such a file is rejected with that explanation.

Nothing is downloaded: every network is built without pretrained weights and filled with
``load_state_dict``. Keypoint conventions: DISK gives pixel indices and ALIKED sub-pixel
positions, both with pixel centres at integers; LoFTR puts the centre of pixel ``i`` at
``i + 0.5`` (kornia's documentation), so 0.5 is subtracted.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from dvf_geo.errors import ConfigError

from .base import BaseMatcher, pad_to_multiple
from .nets import (build_lightglue, load_checkpoint, load_into, run_lightglue, strip_prefix,
                   to_tensor)

#: ALIKED variants tried in turn until one fits the weights (n16rot has n16's shapes).
ALIKED_MODELS = ("aliked-n16", "aliked-n32", "aliked-t16")
#: Offset of LoFTR's coordinates from pixel-centre-at-integer ones.
LOFTR_OFFSET = 0.5


def split_weights(paths: list[Path], name: str
                  ) -> tuple[dict[str, Any], dict[str, Any], Path, Path]:
    """Extractor and matcher state dicts from one combined file or two files.

    Returns
    -------
    extractor, matcher, extractor_path, matcher_path
    """
    if len(paths) >= 2:
        extractor = load_checkpoint(paths[0], name)
        if isinstance(extractor.get("extractor"), dict):
            extractor = extractor["extractor"]
        return extractor, load_checkpoint(paths[1], name), paths[0], paths[1]
    path = paths[0]
    both = load_checkpoint(path, name)
    if isinstance(both.get("extractor"), dict) and isinstance(both.get("matcher"), dict):
        return both["extractor"], both["matcher"], path, path
    extractor, matcher = ({k.removeprefix(p): v for k, v in both.items() if k.startswith(p)}
                          for p in ("extractor.", "matcher."))
    if not extractor or not matcher:
        raise ConfigError(f"matcher '{name}' needs extractor and LightGlue weights: one file "
                          "with both ('extractor'/'matcher' entries) or two files joined by "
                          "the path separator", path)
    return extractor, matcher, path, path


class LightGlueMatcher(BaseMatcher):
    """DISK or ALIKED keypoints matched by LightGlue, on the CPU.

    Parameters
    ----------
    features
        ``"disk"`` or ``"aliked"``.
    weights
        Weight file(s), see the module documentation.
    max_keypoints
        Keypoints per image.
    min_conf
        LightGlue's match confidence cut (``filter_threshold``).
    **kwargs
        ``threads``, ``normalize``, ``refine`` of :class:`BaseMatcher`.
    """

    def __init__(self, features: str, weights: list[Path], max_keypoints: int = 4096,
                 min_conf: float = 0.1, **kwargs: Any) -> None:
        if features not in ("disk", "aliked"):
            raise ValueError(f"unknown LightGlue features {features!r}")
        self.refine_default = features == "disk"  # DISK keypoints are whole pixels
        super().__init__(max_keypoints=max_keypoints, **kwargs)
        self.features = features
        self.name = f"lightglue-{features}"
        self.weights = [Path(p) for p in weights]
        self.min_conf = float(min_conf)
        self._glue: Any = None

    def _build(self) -> Any:
        extractor_sd, matcher_sd, extractor_path, matcher_path = split_weights(self.weights,
                                                                               self.name)
        if self.features == "disk":
            from kornia.feature import DISK
            net = DISK()
            load_into(net, strip_prefix(extractor_sd, "extractor."), extractor_path, self.name)
        else:
            net = self._aliked(strip_prefix(extractor_sd, "extractor."), extractor_path)
        self._glue = build_lightglue(matcher_sd, matcher_path, self.name,
                                     filter_threshold=self.min_conf)
        return net.eval()

    def _aliked(self, state: dict[str, Any], path: Path) -> Any:
        from kornia.feature import ALIKED
        error: ConfigError | None = None
        for model_name in ALIKED_MODELS:
            net = ALIKED(model_name=model_name, max_num_keypoints=self.max_keypoints)
            try:
                load_into(net, dict(state), path, self.name)
                return net
            except ConfigError as exc:
                error = error or exc
        raise error  # type: ignore[misc]

    def _match(self, g0: np.ndarray, g1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        net = self.model
        feats = [self._detect(net, g) for g in (g0, g1)]
        i0, i1, score = run_lightglue(self._glue, (feats[0][0], feats[1][0]),
                                      (feats[0][1], feats[1][1]), (g0.shape, g1.shape))
        return (feats[0][0][i0].double().numpy(), feats[1][0][i1].double().numpy(),
                score.double().numpy())

    def _detect(self, net: Any, grey: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Keypoints ``(N, 2)`` and descriptors ``(N, D)`` of one grey image."""
        if self.features == "disk":
            out = net(to_tensor(pad_to_multiple(grey, 16), channels=3), n=self.max_keypoints)[0]
        else:
            out = net(to_tensor(grey, channels=3))[0]
        kp, desc = out.keypoints, out.descriptors
        keep = (kp[:, 0] <= grey.shape[1] - 1) & (kp[:, 1] <= grey.shape[0] - 1)
        return kp[keep], desc[keep]


class LoftrMatcher(BaseMatcher):
    """kornia's LoFTR with user weights, on the CPU.

    Parameters
    ----------
    weights
        ``[path]`` of a LoFTR checkpoint (a ``state_dict``, or ``{"state_dict": ...}``).
    max_keypoints
        Keep at most this many matches, the most confident.
    min_conf
        Coarse matching threshold (LoFTR's ``thr``).
    **kwargs
        ``threads``, ``normalize``, ``refine`` of :class:`BaseMatcher`.
    """

    name = "loftr"
    refine_default = False  # LoFTR's fine stage is sub-pixel

    def __init__(self, weights: list[Path], max_keypoints: int = 4096, min_conf: float = 0.2,
                 **kwargs: Any) -> None:
        super().__init__(max_keypoints=max_keypoints, **kwargs)
        self.weights = Path(weights[0])
        self.min_conf = float(min_conf)

    def _build(self) -> Any:
        import copy

        from kornia.feature import LoFTR
        from kornia.feature.loftr.loftr import default_cfg
        ckpt = load_checkpoint(self.weights, self.name)
        state = ckpt["state_dict"] if isinstance(ckpt.get("state_dict"), dict) else ckpt
        state = strip_prefix(state, "matcher.")
        if any(".rbr_dense." in k for k in state):
            raise ConfigError("this is an EfficientLoFTR checkpoint, which kornia's LoFTR "
                              "cannot load (another architecture); give a LoFTR checkpoint",
                              self.weights)
        config = copy.deepcopy(default_cfg)
        config["match_coarse"]["thr"] = self.min_conf
        net = LoFTR(pretrained=None, config=config)
        load_into(net, state, self.weights, self.name)
        return net.eval()

    def _match(self, g0: np.ndarray, g1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        out = self.model({"image0": to_tensor(g0), "image1": to_tensor(g1)})
        score = out["confidence"].double()
        order = torch.argsort(score, descending=True)[: self.max_keypoints]
        xy0 = out["keypoints0"][order].double() - LOFTR_OFFSET
        xy1 = out["keypoints1"][order].double() - LOFTR_OFFSET
        return xy0.numpy(), xy1.numpy(), score[order].numpy()
