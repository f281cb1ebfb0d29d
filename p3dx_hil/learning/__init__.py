"""Learning on the robots: the PettingZoo environment on the run loop, the learning session of `p3dx-hil learn`
(episodes, records, resume), and placing the robots at an episode's starts. The paper's math of it lives in
`controllers` (`controllers.experience`, `controllers.learning`)."""
