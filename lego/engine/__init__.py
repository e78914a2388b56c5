"""The engine: Lightning training (lit, datamodules, callbacks, trainer, train), the pretrained stem, evaluation, the public protocol (official), checkpoints and how a run stops."""
