"""The variable client: applies the newest weights the link holds to the actor's network and tracks the
version acted with. The network is built from the first weights message (it carries the hyperparameters),
so actors never need the learner's model config. A payload that fails to decode or does not fit is refused
(counted, logged) and the previous weights are kept: a corrupt broadcast can never stop an actor."""

from __future__ import annotations

import logging

from torch import nn

from common.link import ActorLink
from common.model import model_from_dict
from common.networks import build_model
from common.wire import WireError, decode_weights

log = logging.getLogger(__name__)


class VariableClient:
    def __init__(self, link: ActorLink, history: int):
        self.link = link
        self.history = history
        self.model: nn.Module | None = None
        self.version = -1
        """Version of the weights in `model`; -1 until the first weights arrive."""
        self.refused = 0

    def poll(self) -> bool:
        """Apply pending weights, if any; True when the model changed."""
        payload = self.link.take_weights()
        if payload is None:
            return False
        try:
            version, model_desc, state_dict = decode_weights(payload)
            cfg = model_from_dict(model_desc, expect=None if self.model is None else self.model.cfg)
            if cfg.history != self.history:
                raise ValueError(f"weights are for k = {cfg.history}, this actor builds k = {self.history} histories")
            # Load into a fresh net: a failed load_state_dict can leave a net half-overwritten.
            model = build_model(cfg)
            model.load_state_dict(state_dict)
            model.eval()
        except (WireError, ValueError, RuntimeError) as exc:
            self.refused += 1
            log.warning("refused a weights payload (keeping version %d): %s", self.version, exc)
            return False
        self.model, self.version = model, version
        return True
