"""The agents of the market: value investors, trend followers and the market maker."""

from .market_maker import MarketMaker
from .state import MarketState
from .traders import Trader, TrendFollower, ValueInvestor

__all__ = ["MarketMaker", "MarketState", "Trader", "TrendFollower", "ValueInvestor"]
