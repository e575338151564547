"""Monte Carlo campaigns (issue 17): a mission flown many times over drawn uncertainties.

So far: the specification and the draws (:mod:`tandemarm.campaign.spec`). The runner
(batches on Dask, Parquet rows, resume) comes next.
"""

from tandemarm.campaign.spec import (
    Campaign,
    RunDraw,
    SpecError,
    Uncertain,
    load_campaign,
    parse_campaign,
)

__all__ = ["Campaign", "RunDraw", "SpecError", "Uncertain", "load_campaign", "parse_campaign"]
