// Which object another user carries, inferred from the states (CarriedObjects), and this user's
// own from its plans (Client.CarriedObjectOf).
using NUnit.Framework;

namespace Pihr.Tests
{
    [TestFixture]
    public class CarriedObjectsTests
    {
        /// <summary>Two objects 12 cm apart (a chess square); u2 in <paramref name="phase"/>, its
        /// virtual hand at <paramref name="hand"/>; u1 idle.</summary>
        private static StateMessage State(string phase, Vec3 hand)
        {
            var s = new StateMessage();
            s.Objects["bPe7"] = new Vec3(1.06, 1.3, 0);
            s.Objects["bPd7"] = new Vec3(0.94, 1.3, 0);
            s.Users["u1"] = new UserStatus { Phase = "idle", Connected = true, HandReal = new Vec3(1, 0.2, 0),
                                             HandVirtual = new Vec3(1, 0.2, 0) };
            s.Users["u2"] = new UserStatus { Phase = phase, Connected = true, HandReal = hand, HandVirtual = hand };
            return s;
        }

        [Test]
        public void TheObjectNearestTheHandAtTheGrabIsCarriedUntilThePlacement()
        {
            var carried = new CarriedObjects();
            carried.ApplyState(State("reaching", new Vec3(1.0, 1.2, 0)), "u1");
            Assert.IsNull(carried.Of("u2"), "reaching: nothing in hand");
            carried.ApplyState(State("holding", new Vec3(1.05, 1.29, 0)), "u1");
            Assert.AreEqual("bPe7", carried.Of("u2"));
            Assert.AreEqual("u2", carried.HolderOf("bPe7"));
            carried.ApplyState(State("carrying", new Vec3(0.95, 1.3, 0)), "u1");  // over the other piece now
            Assert.AreEqual("bPe7", carried.Of("u2"), "kept while carried, wherever the hand goes");
            carried.ApplyState(State("returning", new Vec3(1.06, 1.06, 0)), "u1");
            Assert.IsNull(carried.Of("u2"), "placed");
            Assert.IsNull(carried.HolderOf("bPe7"));
        }

        [Test]
        public void AStateMissedBetweenStillFindsTheObject()
        {
            var carried = new CarriedObjects();
            carried.ApplyState(State("reaching", new Vec3(1.0, 1.2, 0)), "u1");
            carried.ApplyState(State("carrying", new Vec3(0.93, 1.31, 0)), "u1");  // holding not seen
            Assert.AreEqual("bPd7", carried.Of("u2"));
        }

        [Test]
        public void NoObjectWithinTheRadiusIsNoneAndStaysNoneUntilPlaced()
        {
            var carried = new CarriedObjects();
            carried.ApplyState(State("reaching", new Vec3(1.0, 1.2, 0)), "u1");
            carried.ApplyState(State("holding", new Vec3(1.0, 1.1, 0)), "u1");  // 20 cm from both
            Assert.IsNull(carried.Of("u2"));
            carried.ApplyState(State("carrying", new Vec3(1.06, 1.3, 0)), "u1");  // by a piece, mid-carry
            Assert.IsNull(carried.Of("u2"), "not inferred mid-carry");
            carried.ApplyState(State("idle", new Vec3(1.0, 1.2, 0)), "u1");
            carried.ApplyState(State("holding", new Vec3(1.06, 1.3, 0)), "u1");  // the next grab
            Assert.AreEqual("bPe7", carried.Of("u2"));
        }

        [Test]
        public void ThisUsersOwnObjectComesFromItsPlansNotTheStates()
        {
            var carried = new CarriedObjects();
            StateMessage s = State("holding", new Vec3(1.06, 1.3, 0));
            s.Users["u1"].Phase = "holding";
            s.Users["u1"].HandVirtual = new Vec3(0.94, 1.3, 0);
            carried.ApplyState(s, "u1");
            Assert.IsNull(carried.Of("u1"), "the state does not say what u1 holds");
            Assert.AreEqual("bPe7", carried.Of("u2"));

            using (var client = new Client("ws://127.0.0.1:9/ws", "u1", "t0k3n"))
            {
                client.Handle(new PlanMessage { Phase = "pick", Object = "wQd1", Prop = "R1", PhysicalTarget = new Vec3(0.3, 0.75, 0),
                                                VirtualTarget = new Vec3(0.94, 0.58, 0), OriginReal = new Vec3(1, 0.2, 0),
                                                OriginVirtual = new Vec3(1, 0.2, 0), Reset = false, ResetPoint = new Vec3(1.95, 0.05, 0) });
                Assert.IsNull(client.CarriedObjectOf("u1"), "reaching");
                client.SendGrabbed();  // no connection: the warp switches all the same
                Assert.AreEqual("wQd1", client.CarriedObjectOf("u1"));
                client.Handle(s);
                Assert.AreEqual("wQd1", client.CarriedObjectOf("u1"), "the state changes nothing of it");
                Assert.AreEqual("bPe7", client.CarriedObjectOf("u2"));
            }
        }
    }
}
