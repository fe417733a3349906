"""Self-contained HTML reports: one processed frame, a sequence's index, an evaluation.

Images are embedded as data URIs (JPEG photographs, PNG maps) and plotly.js once per page (or, in a
sequence, one ``plotly.min.js`` beside the frames' folders that each page loads by a relative URL), so a
report works offline. The plotly Python package is never imported: figures are plain dicts for
plotly.js, whose bundle is read from the installed package's data folder.
"""

from stereopipe.htmlreport.evaluation import write_eval_report
from stereopipe.htmlreport.frame import write_frame_report
from stereopipe.htmlreport.page import PLOTLY_JS_NAME, write_plotly_js
from stereopipe.htmlreport.sequence import write_sequence_index

__all__ = ["PLOTLY_JS_NAME", "write_eval_report", "write_frame_report", "write_plotly_js", "write_sequence_index"]
