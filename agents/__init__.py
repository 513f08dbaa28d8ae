"""The agents of the market: linear traders (value investors, trend followers, contrarians),
any Python strategy, the market maker, and the trader book they are stored in."""

from .book import TraderBook
from .market_maker import MarketMaker
from .state import MarketState
from .traders import Contrarian, LinearTrader, Trader, TrendFollower, ValueInvestor

__all__ = [
    "Contrarian", "LinearTrader", "MarketMaker", "MarketState", "Trader", "TraderBook",
    "TrendFollower", "ValueInvestor",
]
