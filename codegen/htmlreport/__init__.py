"""``servogen report``: one self-contained HTML page of a drive's design, verification, PIL and sweep.

    figures   computed responses and records -> PNG plots (matplotlib, Agg)
    page      the stages, the numbers beside each plot (from the commands' JSON), the HTML
    command   arguments and DIR/index.html, DIR/figures/*.png
"""
