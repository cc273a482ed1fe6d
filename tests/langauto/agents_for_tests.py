"""Agents that fail on purpose, to check that the runner records failures and goes on."""

import os

from langauto.agents.expert import ExpertAgent


class RaisesAgent(ExpertAgent):
    name = "raises"

    def act(self, obs):
        if obs.step == 30:
            raise RuntimeError("steering column fell off")
        return super().act(obs)


class DiesAgent(ExpertAgent):
    name = "dies"

    def act(self, obs):
        if obs.step == 10:
            os._exit(3)  # as if libsumo segfaulted
        return super().act(obs)


class HangsAgent(ExpertAgent):
    name = "hangs"

    def act(self, obs):
        if obs.step == 5:
            import time

            time.sleep(120)  # as if the simulator hung
        return super().act(obs)
