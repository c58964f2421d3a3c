"""The names of the report's figures, one job each (``oysterflow plots --figure``).

Kept apart from :mod:`oysterflow.plots`, which imports matplotlib, so that the
workflow can list the figures when it parses.
"""

FIGURES = ("size_frequency", "length_2d_3d", "residual_histogram", "residual_vs_area",
           "azimuth_rose", "reef_map", "qa_gallery", "feret_length", "yaw_rose")
EVALUATION_FIGURES = ("buffer_accuracy",)  # these need the evaluation against reference lines
