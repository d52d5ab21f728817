//! Every learner beside the victim's own PPO, each on the one PPO core of
//! `rl`: the AGMR adversary's mask network, SA-RL's perturbation network and
//! PA-AD's director, robust Sarsa's Q, and the defence (the victim fine-tuned
//! under AGMR).

pub mod adversary;
pub mod defense;
pub mod sarl;
pub mod sarsa;
