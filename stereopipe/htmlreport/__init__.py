"""Self-contained HTML reports: one processed frame, a sequence's index, an evaluation.

Images are embedded as PNG data URIs and plotly.js once per page, so a report works offline. plotly is
imported only while a report is written (``stereopipe --help`` does not load it).
"""

from stereopipe.htmlreport.evaluation import write_eval_report
from stereopipe.htmlreport.frame import write_frame_report
from stereopipe.htmlreport.sequence import write_sequence_index

__all__ = ["write_eval_report", "write_frame_report", "write_sequence_index"]
