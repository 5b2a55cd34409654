"""``servogen sweep``: the generated ISR against a production line's spread of drives.

    variants   [sweep] spreads     -> seeded factors, each variant's plants (40-digit ZOH)
    linear     a variant's plants  -> margins and stability of the VCM, PZT and dual loops, |S(j100)|
    evaluate   a batch of variants -> rows: the linear figures and the ISR's scenario metrics
                                      (K variants in one batched C loop)
    run        the whole sweep     -> batches on Dask (or in process), the table and its summary
"""
