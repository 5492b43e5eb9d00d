//! NAO right arm over NAOqi's qi messaging protocol.
