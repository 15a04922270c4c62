"""A SAP agent on ViT-like heavy-tailed features, for the precision plans (issue 11).

    python generate_heavy_tailed.py        # -> weights/precision/sap_heavy_tail/

The committed fixtures' features already carry a few outlier channels (|x| 25-90) and
register tokens; real ViTs are heavier still: here a few more channels are scaled x50 and a
few patch tokens get a x8 norm, so that SAP's attention scores (products of query and key
projections of those features) reach the 1e3 range where f16 rounding of the query/key
weights moves them by ~1. Everything else is generate_fixtures.py's generator and model,
with a fixed seed. Not under weights/fixtures: in f16 everywhere this trace is not expected
to pass verify (that is the point), and the tests there require every fixture to.
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import generate_fixtures as gf  # noqa: E402
from model import make_config  # noqa: E402
from world import FeatureWorld  # noqa: E402

OUT = os.path.join(gf.REPO, "weights", "precision", "sap_heavy_tail")
CHANNEL_GAIN = 50.0
HEAVY_CHANNELS = 3
TOKEN_GAIN = 8.0
HEAVY_TOKENS = 2


class HeavyTailedWorld(FeatureWorld):
    """FeatureWorld with a few channels x50 and a few high-norm patch tokens."""

    def __init__(self, rng, tokens, embed_dim, **kw):
        super().__init__(rng, tokens, embed_dim, **kw)
        free = np.setdiff1d(np.arange(embed_dim), self.outliers)
        self.heavy_channels = rng.choice(free, size=HEAVY_CHANNELS, replace=False)
        self.heavy_tokens = rng.choice(tokens - self.registers, size=HEAVY_TOKENS, replace=False)

    def render(self, pose):
        f = super().render(pose).astype(np.float32)
        f[:, self.heavy_channels] *= CHANNEL_GAIN
        f[self.heavy_tokens] *= TOKEN_GAIN
        assert np.abs(f).max() < 6e4, "features must stay finite in f16"
        return f.astype(np.float16)


SPEC = gf.FixtureSpec(
    "sap_heavy_tail", 111, 80,
    make_config("sap", qk_dim=32, value_dim=4, tokens=36, embed_dim=64,
                **dict(gf.SMALL_DEFAULTS, hidden_size=48, activation="gelu")))


def main() -> int:
    gf.FeatureWorld = HeavyTailedWorld  # generate() builds its world from this name
    gf.generate(SPEC, OUT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
