// The local body warp on known values: one redirection, then a whole pick and place as the server
// sends it (with a reset, a plan sent again, the place plan's warp origin, the state between
// plans), and the table frame conversion.
using NUnit.Framework;

namespace Pihr.Tests
{
    [TestFixture]
    public class BodyWarpTests
    {
        /// <summary>Exact to 1e-12 m on x, y; the warp never moves the hand up or down (z = 0 exactly).</summary>
        internal static void AssertOffset(Vec3 want, Vec3 got, string what)
        {
            Assert.AreEqual(want.X, got.X, 1e-12, what + " (x): " + got);
            Assert.AreEqual(want.Y, got.Y, 1e-12, what + " (y): " + got);
            Assert.AreEqual(0.0, got.Z, 0.0, what + " (z): " + got);
        }

        /// <summary>A plan for V1 on R1 (reset point (2, 0)): from its origins (real, virtual), the
        /// warp from its warp origins, to its targets (physical, virtual).</summary>
        private static PlanMessage Plan(string phase, bool reset, Vec3 originReal, Vec3 originVirtual,
                                        Vec3 warpOriginReal, Vec3 warpOriginVirtual, Vec3 physical, Vec3 @virtual)
        {
            return new PlanMessage
            {
                Phase = phase, Object = "V1", Prop = "R1", Reset = reset, ResetPoint = new Vec3(2, 0, 0),
                OriginReal = originReal, OriginVirtual = originVirtual, WarpOriginReal = warpOriginReal,
                WarpOriginVirtual = warpOriginVirtual, PhysicalTarget = physical, VirtualTarget = @virtual
            };
        }

        private static PlanMessage Pick()
        {
            Vec3 real = new Vec3(1, 0, 0), shown = new Vec3(1.1, 0, 0);
            return Plan("pick", true, real, shown, real, shown, new Vec3(0.5, 0.5, 0), new Vec3(0.7, 0.5, 0));
        }

        /// <summary>The place after <see cref="Pick"/>, its warp from 1 cm past the prop (a grab seen early).</summary>
        private static PlanMessage Place()
        {
            return Plan("place", false, new Vec3(0.5, 0.5, 0), new Vec3(0.7, 0.5, 0), new Vec3(0.51, 0.5, 0),
                        new Vec3(0.71, 0.5, 0), new Vec3(1.5, 0.5, 0), new Vec3(1.5, 0.8, 0));
        }

        /// <summary>From (0, 0) carrying (0.1, 0) to the real target (1, 0), virtual (1, 0.2).</summary>
        [TestCase(0.0, 0.0, 0.5, 0.1, 0.0)]   // at the origin (its height ignored)
        [TestCase(1.0, 0.0, 0.5, 0.0, 0.2)]   // on the target
        [TestCase(0.5, 0.0, 0.0, 0.05, 0.1)]  // half way
        [TestCase(2.0, 0.0, 0.0, 0.1 / 3.0, 0.4 / 3.0)]  // beyond the target: α = 2/3
        public void ARedirectionIsExactAtBothEnds(double hx, double hy, double hz, double ox, double oy)
        {
            var r = new Redirection(new Vec3(0, 0, 0), new Vec3(0.1, 0, 0), new Vec3(1, 0, 0), new Vec3(1, 0.2, 0));
            AssertOffset(new Vec3(ox, oy, 0), r.OffsetAt(new Vec3(hx, hy, hz)), "hand (" + hx + ", " + hy + ")");
        }

        [Test]
        public void APlanWithAResetUnwindsToTheResetPointThenWarpsToTheTargets()
        {
            var warp = new BodyWarp();
            Assert.IsFalse(warp.ApplyPlan(Pick()), "a new plan");
            Assert.AreEqual(WarpStage.ToReset, warp.Stage);
            Assert.IsTrue(warp.ResetPending);
            AssertOffset(new Vec3(0.1, 0, 0), warp.Offset(new Vec3(1, 0, 0)), "at the origin");
            AssertOffset(Vec3.Zero, warp.Offset(new Vec3(2, 0, 0)), "at the reset point");
            warp.ApplyResetClear();
            Assert.IsFalse(warp.ResetPending);
            AssertOffset(Vec3.Zero, warp.Offset(new Vec3(2, 0, 0)), "from the reset point");
            AssertOffset(new Vec3(0.2, 0, 0), warp.Offset(new Vec3(0.5, 0.5, 0)), "on the prop");
            Assert.AreEqual(new Vec3(0.5, 0.5, 0), warp.CurrentRealTarget.Value);
        }

        [Test]
        public void TheSamePlanAgainIsRecognisedAndGoesBackToTheReset()
        {
            var warp = new BodyWarp();
            warp.ApplyPlan(Pick());
            warp.ApplyResetClear();
            Assert.IsTrue(warp.ApplyPlan(Pick()), "the same plan again");
            Assert.AreEqual(WarpStage.ToReset, warp.Stage, "sent again with reset true: back to the reset");
        }

        [Test]
        public void APlanSentAgainAfterTheResetWarpsFromTheResetPointEvenInARestartedApp()
        {
            var resent = (PlanMessage)Protocol.Parse(Pick().ToJson());
            resent.Reset = false;
            resent.WarpOriginReal = resent.WarpOriginVirtual = new Vec3(2, 0, 0);
            var warp = new BodyWarp();
            warp.ApplyPlan(Pick());
            foreach (BodyWarp w in new[] { warp, new BodyWarp() })
            {
                w.ApplyPlan(resent);
                AssertOffset(Vec3.Zero, w.Offset(new Vec3(2, 0, 0)), "sent again after the reset");
                AssertOffset(new Vec3(0.1, 0, 0), w.Offset(new Vec3(1.25, 0.25, 0)), "sent again: half way");
            }
        }

        [Test]
        public void AGrabCarriesTheOffsetAndThePlacePlanStartsAtItsWarpOrigin()
        {
            var warp = new BodyWarp();
            warp.ApplyPlan(Pick());
            warp.ResetDone();
            warp.Grabbed();
            Assert.AreEqual(WarpStage.Holding, warp.Stage);
            AssertOffset(new Vec3(0.2, 0, 0), warp.Offset(new Vec3(0.3, 0.3, 0)), "holding");
            AssertOffset(new Vec3(0.2, 0, 0), warp.CarriedOffset, "carried");
            warp.ApplyPlan(Place());
            Assert.AreEqual(new Vec3(0.51, 0.5, 0), warp.Active.Origin, "a place plan starts at its warp origin");
            AssertOffset(new Vec3(0.2, 0, 0), warp.Offset(new Vec3(0.51, 0.5, 0)), "place: at the origin");
            AssertOffset(new Vec3(0, 0.3, 0), warp.Offset(new Vec3(1.5, 0.5, 0)), "place: on the target");
            warp.Placed(new Vec3(1.5, 0.45, 0));
            AssertOffset(new Vec3(0, 0.35, 0), warp.Offset(new Vec3(0, 0, 0)), "placed: virtual target − where the prop stands");
        }

        [Test]
        public void TheObjectIsInHandFromTheGrabToThePlacement()
        {
            var warp = new BodyWarp();
            Assert.IsNull(warp.CarriedObject, "no plan");
            warp.ApplyPlan(Pick());
            Assert.IsNull(warp.CarriedObject, "reset before the pick");
            warp.ResetDone();
            Assert.IsNull(warp.CarriedObject, "reaching");
            warp.Grabbed();
            Assert.AreEqual("V1", warp.CarriedObject, "holding");
            var place = Place();
            place.Reset = true;
            warp.ApplyPlan(place);
            Assert.AreEqual("V1", warp.CarriedObject, "reset before the place: still in hand");
            warp.ResetDone();
            Assert.AreEqual("V1", warp.CarriedObject, "carrying");
            warp.Placed();
            Assert.IsNull(warp.CarriedObject, "placed");

            var restarted = new BodyWarp();  // an app restarted while holding: no pick plan
            restarted.ApplyPlan(Place());
            restarted.Placed();
            var held = new StateMessage();
            held.Users["u1"] = new UserStatus { Phase = "holding", Connected = true, HandReal = Vec3.Zero, HandVirtual = Vec3.Zero };
            restarted.ApplyState(held, "u1");
            Assert.AreEqual(WarpStage.Holding, restarted.Stage);
            Assert.IsNull(restarted.CarriedObject, "holding after a move before's place plan: not that plan's object");
        }

        [Test]
        public void WithoutAWarpOriginAPlanStartsAtOriginReal()
        {
            var place = Place();
            place.WarpOriginReal = place.WarpOriginVirtual = null;  // an older server
            var placed = new BodyWarp();  // a warp that has just placed (its own carried offset)
            placed.ApplyPlan(Place());
            placed.Placed(new Vec3(1.5, 0.45, 0));
            foreach (BodyWarp warp in new[] { new BodyWarp(), placed })
            {
                warp.ApplyPlan(place);
                Assert.AreEqual(new Vec3(0.5, 0.5, 0), warp.Active.Origin);
                AssertOffset(new Vec3(0.2, 0, 0), warp.Offset(new Vec3(0.5, 0.5, 0)), "at origin_real");
            }
        }

        [Test]
        public void BetweenPlansTheStateSaysTheCarriedOffset()
        {
            var held = new StateMessage();
            held.Users["u1"] = new UserStatus { Phase = "holding", Connected = true, HandReal = new Vec3(0.4, 0.3, 0),
                                                HandVirtual = new Vec3(0.45, 0.2, 0) };
            var fresh = new BodyWarp();
            fresh.ApplyState(held, "u1");
            Assert.AreEqual(WarpStage.Holding, fresh.Stage);
            AssertOffset(new Vec3(0.05, -0.1, 0), fresh.Offset(Vec3.Zero), "holding, from the state");

            var warp = new BodyWarp();
            warp.ApplyPlan(Place());
            held.Users["u1"].Phase = "carrying";
            warp.ApplyState(held, "u1");
            Assert.AreEqual(WarpStage.ToTarget, warp.Stage, "a carrying state leaves the warp to the plan");
        }

        [Test]
        public void ClearForgetsEverything()
        {
            var warp = new BodyWarp();
            warp.ApplyPlan(Pick());
            warp.Clear();
            Assert.IsNull(warp.Active);
            Assert.IsNull(warp.Plan);
            AssertOffset(Vec3.Zero, warp.Offset(new Vec3(1, 0, 0)), "cleared");
        }

        [Test]
        public void TheTableFrameSwapsUnitysSecondAndThirdAxes()
        {
            Vec3 table = TableFrame.FromUnityLocal(1, 2, 3);
            Assert.AreEqual(new Vec3(1, 3, 2), table);
            double ux, uy, uz;
            TableFrame.ToUnityLocal(table, out ux, out uy, out uz);
            Assert.AreEqual(1.0, ux, 0.0);
            Assert.AreEqual(2.0, uy, 0.0);
            Assert.AreEqual(3.0, uz, 0.0);
        }
    }
}
