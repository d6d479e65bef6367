"""Text2Dir (DHAGrasp Sec. V-B1): text- and shape-conditioned diffusion over the dual-hand
affordance directions D and masks M. See docs/text2dir.md.

    from dhagrasp_warp.text2dir import Text2Dir, parse_text
    model = Text2Dir.load("ckpt/", "cpu")
    D, M = model.sample(points, log_scale, "hold the lid with the right hand, body with the left", n=8)
"""

from .model import Text2Dir, Text2DirConfig
from .parser import Affordance, ParseError, TemplateParser, Vocabulary, parse_text

__all__ = ["Affordance", "ParseError", "TemplateParser", "Text2Dir", "Text2DirConfig", "Vocabulary", "parse_text"]
