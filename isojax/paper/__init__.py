"""The paper's method exactly (`MatchConfig.paper()`): spectral embedding, sign flips, Hungarian, greedy (Sec. 3-5).

    method: one pair, the stages in order (`run`)
    engine: many pairs at once, each stage one batched call over pairs padded to one size
"""
