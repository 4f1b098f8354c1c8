"""MT-AFA-PredNet and its baselines, torch only (no imports from the rest of the project).

Every model is built by name from one `ModelConfig`, exposes `.name` and `.config`, and shares one
interface: `forward(frames, actions) -> SequenceOutput` for training, `init_state(batch)` and
`step(frame, action, state) -> (prediction of the next frame, state, internals or None)` for the online
loop. copy_last has no parameters: a training loop reports its loss and skips the optimiser.
"""

import dataclasses

from torch import nn

from model.baselines import ConvLSTMPredictor, ConvLSTMState, CopyLast, CopyLastState, LSTMPredictor, LSTMState
from model.config import HEADS, PRESETS, ModelConfig
from model.interface import SequenceOutput, StepInternals, batch_dims, carry_state, concat_states, states_along
from model.mtafa import MTAFAPredNet, PredNetState

# name -> (class, the config fields that define the variant, overriding the given config)
_VARIANTS: dict[str, tuple[type[nn.Module], dict]] = {
    "mtafa": (MTAFAPredNet, {"use_action": True}),
    "copy_last": (CopyLast, {}),
    "lstm": (LSTMPredictor, {"use_action": False}),
    "lstm_action": (LSTMPredictor, {"use_action": True}),
    "prednet": (MTAFAPredNet, {"num_units": 1, "use_action": False}),
    # The capacity-matched control: MT-AFA-PredNet's N = 3 units, mixed equally whatever the action (only
    # the attention's 27 parameters are missing), so a comparison isolates the attention.
    "mtafa_noaction": (MTAFAPredNet, {"use_action": False}),
    "convlstm_action": (ConvLSTMPredictor, {"use_action": True}),
}
MODEL_NAMES = tuple(_VARIANTS)


def build_model(name: str, config: ModelConfig) -> nn.Module:
    """The model `name` (one of MODEL_NAMES); its `.config` is `config` with the variant's fields set."""
    if name not in _VARIANTS:
        raise ValueError(f"unknown model {name!r}; valid names: {', '.join(MODEL_NAMES)}")
    cls, fields = _VARIANTS[name]
    return cls(dataclasses.replace(config, **fields))


__all__ = [
    "HEADS", "MODEL_NAMES", "PRESETS", "ConvLSTMPredictor", "ConvLSTMState", "CopyLast", "CopyLastState", "LSTMPredictor", "LSTMState", "MTAFAPredNet",
    "ModelConfig", "PredNetState", "SequenceOutput", "StepInternals", "batch_dims", "build_model", "carry_state", "concat_states", "states_along",
]
